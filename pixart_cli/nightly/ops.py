"""The store's operations besides a night: ``--status``, ``--prune [--dry-run]`` and ``--use RUN``.

:func:`status` says which calibration is current and how the last runs went, and whether the store
is healthy (the last night accepted, a night within ``expect_every_h`` hours, ``current`` usable);
:func:`prune` applies the retention rules by hand; :func:`use` points ``current`` at an accepted
run (a roll-back). Both writers take the nightly lock and append a history line (``event`` prune /
use). docs/nightly.md.
"""

from __future__ import annotations

import datetime as dt
import os
from pathlib import Path
from typing import Any

from pixart_cli import io
from pixart_cli.errors import UsageError
from pixart_cli.models.nightly import HistoryLine, NightlyConfig, PrunedItem
from pixart_cli.nightly import retention
from pixart_cli.nightly.store import (
    HISTORY,
    LOCK,
    RUN_LINE,
    RUNS,
    NightlyLock,
    append_history,
    check_run,
    current_state,
    disk_bytes,
    read_history,
    run_folders,
    switch_current,
)


def _when(text: str) -> dt.datetime | None:
    try:
        t = dt.datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        return None
    return t if t.tzinfo else t.replace(tzinfo=dt.UTC)


def _brief(h: HistoryLine) -> dict[str, Any]:
    return {"date": h.date, "event": h.event, "verdict": h.verdict, "exit_code": h.exit_code,
            "run_dir": h.run_dir, "rms_px": h.rms_px, "moved": h.moved,
            "intrinsics_changed": h.intrinsics_changed, "stale": h.stale, "reason": h.reason,
            "disk_bytes": h.disk_bytes}


def status(config: NightlyConfig, output: Path, now: dt.datetime, tail: int = 10) -> dict[str, Any]:
    """The store's state as a JSON-able document; ``healthy`` false with ``problems`` when the
    last night was not accepted, no night ran within ``config.expect_every_h`` hours, or there
    is no usable ``current``."""
    problems: list[str] = []
    history = read_history(output / HISTORY)
    nights = [h for h in history if h.event == "run"]
    state = current_state(output)
    current: dict[str, Any] | None = None
    if state.run is not None:
        from pixart_cli.models.result import Result

        line = io.read_model(state.run / RUN_LINE, HistoryLine)
        result = io.read_model(state.run / "result.json", Result)
        current = {"run_dir": os.path.relpath(state.run, output), "date": line.date,
                   "rms_px": result.rms_px, "cameras": [c.name for c in result.cameras],
                   "previous": line.previous,
                   "drift": [d.model_dump(mode="json") for d in line.cameras]}
    elif state.problem is not None:
        problems.append(f"current is not usable: {state.problem}")
    else:
        problems.append("no current calibration yet")
    last = nights[-1] if nights else None
    hours = None
    if last is None:
        problems.append("no nightly run yet")
    else:
        if last.verdict != "accepted":
            problems.append(f"last run {last.date} {last.verdict}"
                            + (f": {last.reason}" if last.reason else ""))
        t = _when(last.date)
        if t is not None:
            hours = (now - t).total_seconds() / 3600.0
            if hours > config.expect_every_h:
                problems.append(f"no run for {hours:.1f} h (since {last.date}; expected every "
                                f"{config.expect_every_h:g} h)")
    runs_bytes = disk_bytes(output / RUNS)
    return {"healthy": not problems, "problems": problems, "now": now.isoformat(),
            "output": str(output), "current": current, "last_run": None if last is None else _brief(last),
            "hours_since_last_run": None if hours is None else round(hours, 2),
            "expect_every_h": config.expect_every_h, "runs": [_brief(h) for h in history[-tail:]],
            "n_run_folders": len(run_folders(output)), "disk_bytes": disk_bytes(output),
            "runs_disk_bytes": runs_bytes}


def _mb(n: int | None) -> str:
    return "-" if n is None else f"{n / 1e6:.1f} MB"


def status_text(doc: dict[str, Any]) -> list[str]:
    """The status document as lines for a human (and a cron mail)."""
    out = [f"pixart nightly: {'healthy' if doc['healthy'] else 'UNHEALTHY'} ({doc['output']})"]
    out += [f"  problem: {p}" for p in doc["problems"]]
    cur = doc["current"]
    if cur is not None:
        rms = "-" if cur["rms_px"] is None else f"{cur['rms_px']:.3f} px"
        out.append(f"current: {cur['run_dir']} from {cur['date']}, rms {rms}, {len(cur['cameras'])} "
                   f"cameras ({', '.join(cur['cameras'])})")
        if cur["drift"]:
            out.append(f"  drift vs the previous accepted run {cur['previous']}:")
            for d in cur["drift"]:
                sig = "" if d["sigma_mm"] is None else f", sigma {d['sigma_mm']:.2f} mm"
                flag = " MOVED" if d["moved"] else ""
                flag += f" intrinsics changed: {', '.join(d['intrinsics_changed'])}" \
                    if d["intrinsics_changed"] else ""
                out.append(f"    {d['camera']}: {d['drift_mm']:.2f} mm / {d['drift_deg']:.3f} deg "
                           f"({d['significance']:.1f} sigma{sig}){flag}")
    out.append(f"last {len(doc['runs'])} history lines:")
    for r in doc["runs"]:
        what = r["verdict"] if r["event"] == "run" else r["event"]
        rms = "-" if r["rms_px"] is None else f"{r['rms_px']:.3f}"
        out.append(f"  {r['date']}  {what:8s} rms {rms:>5s}  {r['run_dir'] or '-'}  "
                   f"{_mb(r['disk_bytes'])}" + (f": {r['reason']}" if r["reason"] else ""))
    out.append(f"disk: {_mb(doc['disk_bytes'])} in {doc['output']} ({doc['n_run_folders']} run "
               f"folders, {_mb(doc['runs_disk_bytes'])})")
    return out


def prune(config: NightlyConfig, output: Path, now: dt.datetime, dry_run: bool) -> list[PrunedItem]:
    """The retention rules by hand: what goes (``dry_run``: nothing is removed and no line is
    written), else removed under the lock with a history line (event prune)."""
    if dry_run:
        return retention.plan(output, config.retention, now)
    with NightlyLock(output / LOCK, config.lock_stale_after_s, config.lock_wait_s):
        done = retention.apply(output, retention.plan(output, config.retention, now))
        append_history(output / HISTORY, HistoryLine(
            schema_version="pixart.nightly-history/1", date=now.isoformat(), verdict="accepted",
            exit_code=0, event="prune", pruned=done, disk_bytes=disk_bytes(output),
            reason=f"pruned by hand: {len(done)} items, {sum(i.bytes for i in done)} bytes"))
    return done


def find_run(output: Path, name: str) -> Path:
    """The run folder ``name`` names: a stamp (``2026-12-14T031500Z``), ``runs/<stamp>`` or a path."""
    for cand in (output / RUNS / name, output / name, Path(name)):
        if cand.is_dir():
            return cand
    raise UsageError(f"--use: no run folder {name!r} in {output / RUNS}")


def use(config: NightlyConfig, output: Path, name: str, now: dt.datetime) -> HistoryLine:
    """Point ``current`` at the accepted run ``name`` by hand (under the lock); a run that is not
    an accepted, validating run of this store is refused (UsageError, exit 2)."""
    run = find_run(output, name)
    problem = check_run(output, run)
    if problem is not None:
        raise UsageError(f"--use {name}: not usable as current: {problem}")
    with NightlyLock(output / LOCK, config.lock_stale_after_s, config.lock_wait_s):
        before = current_state(output)
        run_line = io.read_model(run / RUN_LINE, HistoryLine)
        switch_current(output, run.resolve())
        rel = os.path.relpath(run.resolve(), output)
        line = HistoryLine(schema_version="pixart.nightly-history/1", date=now.isoformat(),
                           verdict="accepted", exit_code=0, event="use", run_dir=rel,
                           previous=before.text, rms_px=run_line.rms_px,
                           reason=f"current set by hand to {rel} (was {before.text or 'none'})")
        append_history(output / HISTORY, line)
    return line
