"""Retention of the nightly store: which run folders and captures go (``retention`` in nightly.json).

:func:`plan` lists what the rules remove, :func:`apply` removes it. The rules (docs/nightly.md):
the newest ``keep_accepted`` accepted runs stay (current and the last accepted run among them
or in addition when older, e.g. after a roll-back), the newest ``keep_rejected`` rejected or failed run
folders stay, a kept run's ``raw.json`` goes once the run is older than ``keep_raw_days``; the run
``current`` points at and the last accepted run are never touched (not even their capture), nor is
anything that is not a published run folder of this store (partial folders, foreign files,
symlinks). A null rule keeps everything of its kind. The night prunes only after an accepted run
switched ``current``; ``pixart nightly --prune`` runs the same plan by hand.
"""

from __future__ import annotations

import datetime as dt
import logging
import os
import shutil
from pathlib import Path

from pixart_cli.models.nightly import PrunedItem, Retention
from pixart_cli.nightly.store import RUNS, accepted_runs, current_state, disk_bytes, run_folders

log = logging.getLogger(__name__)

RAW = ("raw.json", "raw.json.gz")


def _age_days(date: str, now: dt.datetime) -> float | None:
    try:
        then = dt.datetime.fromisoformat(date.replace("Z", "+00:00"))
    except ValueError:
        return None
    if then.tzinfo is None:
        then = then.replace(tzinfo=dt.UTC)
    return (now - then).total_seconds() / 86400.0


def plan(output: Path, retention: Retention, now: dt.datetime) -> list[PrunedItem]:
    """What the retention rules remove from ``output`` at ``now`` (nothing is touched here)."""
    folders = run_folders(output)
    protected = set()
    state = current_state(output)
    if state.run is not None:
        protected.add(state.run.resolve())
    good = accepted_runs(output, newest=1)
    if good:
        protected.add(good[-1].resolve())
    items: list[PrunedItem] = []
    gone: set[Path] = set()
    accepted = [f for f, line in folders if line is not None and line.verdict == "accepted"]
    others = [f for f, line in folders if line is not None and line.verdict != "accepted"]
    for kind, rule, group in (("keep_accepted", retention.keep_accepted, accepted),
                              ("keep_rejected", retention.keep_rejected, others)):
        if rule is None:
            continue
        for k, folder in enumerate(reversed(group)):     # newest first
            if k < rule or folder.resolve() in protected:
                continue   # the newest N, and current / the last accepted run even when older
            items.append(PrunedItem(run_dir=os.path.relpath(folder, output), what="run",
                                    bytes=disk_bytes(folder), why=f"{kind} {rule}"))
            gone.add(folder)
    if retention.keep_raw_days is not None:
        for folder, line in folders:
            if line is None or folder in gone or folder.resolve() in protected:
                continue
            age = _age_days(line.date, now)
            if age is None or age <= retention.keep_raw_days:
                continue
            for name in RAW:
                raw = folder / name
                if raw.is_file() and not raw.is_symlink():
                    items.append(PrunedItem(run_dir=os.path.relpath(folder, output), what="raw",
                                            bytes=raw.stat().st_size,
                                            why=f"keep_raw_days {retention.keep_raw_days:g}"))
    return items


def apply(output: Path, items: list[PrunedItem]) -> list[PrunedItem]:
    """Remove what :func:`plan` listed (only inside ``output/runs/``); returns what was removed
    (an item that cannot be removed is logged and left out)."""
    runs = (output / RUNS).resolve()
    done = []
    for item in items:
        folder = output / item.run_dir
        if folder.is_symlink() or folder.resolve().parent != runs:
            log.warning("%s: not a run folder of %s, left alone", folder, runs)
            continue
        try:
            if item.what == "run":
                shutil.rmtree(folder)
            else:
                for name in RAW:
                    if (folder / name).is_file():
                        (folder / name).unlink()
        except OSError as exc:
            log.warning("%s: cannot prune (%s): %s", folder, item.why, exc.strerror or exc)
            continue
        log.info("pruned %s %s (%s, %d bytes)", item.what, item.run_dir, item.why, item.bytes)
        done.append(item)
    return done
