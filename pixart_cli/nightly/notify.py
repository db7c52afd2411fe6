"""Alerts after a night: the ``notify`` command of nightly.json (docs/nightly.md "Alerts").

:func:`events` names what happened (rejected, drift, error, stale); :func:`send` runs the
configured command through the shell when one of them is in ``notify.on``, with the run's summary
in ``PIXART_NIGHTLY_*`` environment variables and as JSON on stdin. The command's failure (exit
status, timeout, not found) is logged and returned as text; it never changes the night's verdict.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import subprocess
from pathlib import Path
from typing import Any

import orjson

from pixart_cli.models.nightly import HistoryLine, Notify

log = logging.getLogger(__name__)

ENV_PREFIX = "PIXART_NIGHTLY_"


def events(line: HistoryLine) -> list[str]:
    """The events of one night: ``error`` / ``stale`` (failed; stale when no new log),
    ``rejected``, and ``drift`` (a camera moved or changed its intrinsics, on a judged night)."""
    out = []
    if line.verdict == "failed":
        out.append("stale" if line.stale else "error")
    if line.verdict == "rejected":
        out.append("rejected")
    if line.moved or line.intrinsics_changed:
        out.append("drift")
    return out


def drift_text(line: HistoryLine) -> list[str]:
    """One sentence per flagged camera: the shift in mm and deg with its sigma, the intrinsics."""
    out = []
    for d in line.cameras:
        if d.moved:
            sig = ""
            if d.sigma_mm is not None and d.sigma_deg is not None:
                sig = f", sigma {d.sigma_mm:.1f} mm / {d.sigma_deg:.3f} deg"
            out.append(f"camera {d.camera} moved {d.drift_mm:.1f} mm / {d.drift_deg:.2f} deg "
                       f"({d.significance:.1f} sigma{sig})")
        if d.intrinsics_changed:
            z = f" ({d.intrinsics_significance:.1f} sigma)" if d.intrinsics_significance else ""
            out.append(f"camera {d.camera} intrinsics changed: {', '.join(d.intrinsics_changed)}{z}")
    return out


def summary(line: HistoryLine, output: Path, current: str | None) -> dict[str, Any]:
    """The JSON document given on stdin (and its fields as environment variables)."""
    evs = events(line)
    text = [f"{line.verdict}: {line.reason}" if line.reason else line.verdict] + drift_text(line)
    return {"event": evs[0] if evs else "", "events": evs, "verdict": line.verdict,
            "exit_code": line.exit_code, "date": line.date, "run_dir": line.run_dir,
            "run_path": str(output / line.run_dir) if line.run_dir else None,
            "output": str(output), "current": current, "rms_px": line.rms_px,
            "moved": line.moved, "intrinsics_changed": line.intrinsics_changed,
            "reason": line.reason, "summary": "; ".join(text),
            "line": line.model_dump(mode="json")}


def environment(doc: dict[str, Any]) -> dict[str, str]:
    """``PIXART_NIGHTLY_<FIELD>`` for every scalar or list field of the summary (lists joined by
    commas, null as empty)."""
    env = {}
    for key, value in doc.items():
        if key == "line":
            continue
        if isinstance(value, list):
            value = ",".join(map(str, value))
        env[ENV_PREFIX + key.upper()] = "" if value is None else str(value)
    return env


def send(notify: Notify | None, line: HistoryLine, output: Path, current: str | None,
         cwd: Path) -> str | None:
    """Run the notify command for this night when one of its events is configured. Returns the
    outcome for the history line (None: nothing to send)."""
    if notify is None:
        return None
    wanted = [e for e in events(line) if e in notify.on]
    if not wanted:
        return None
    doc = summary(line, output, current)
    doc["event"], doc["events"] = wanted[0], wanted
    env = {**os.environ, **environment(doc)}
    try:
        code, err = _run(notify.command, orjson.dumps(doc), env, cwd, notify.timeout_s)
    except subprocess.TimeoutExpired:
        why = f"notify failed: timed out after {notify.timeout_s:g} s"
    except OSError as exc:
        why = f"notify failed: {exc.strerror or exc}"
    else:
        if code == 0:
            return f"sent ({', '.join(wanted)})"
        tail = err.decode(errors="replace").strip().splitlines()[-1:] or [""]
        why = f"notify failed: exit {code}" + (f": {tail[0][:200]}" if tail[0] else "")
    log.warning("%s (command %r); the verdict stands", why, notify.command)
    return why


def _run(command: str, stdin: bytes, env: dict[str, str], cwd: Path,
         timeout_s: float) -> tuple[int, bytes]:
    """Run ``command`` through /bin/sh in its own process group (so a timeout kills what it
    started too); (exit status, stderr). Its stdout is discarded."""
    proc = subprocess.Popen(command, shell=True, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, env=env, cwd=cwd, start_new_session=True)
    try:
        _, err = proc.communicate(stdin, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise
    return proc.returncode, err
