"""Unattended recalibration: ``nightly.stage.run(config, config_dir) -> NightlyOutcome``.

One run: capture (replay of the newest log, or a live bus for a while) -> filter -> merge -> job
(initialised from the last accepted calibration) -> solve, then the gates (RMS, observations per
camera, moves against the last accepted calibration). An accepted run moves the ``current`` symlink
atomically to its dated folder; a rejected or failed one leaves ``current`` alone. Every run appends
one line to ``history.jsonl``. A lock file serialises runs. Layout and rules: docs/nightly_localize.md.

Drift judgement (nightly/drift.py): the two calibrations are aligned by a rigid motion fitted
robustly to one moved camera, and each camera's remaining change is judged in mm, deg and combined
relative sigmas. The lock, history and ``current`` pointer live in pixart_cli/nightly/store.py.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import hashlib
import logging
import os
import shutil
import signal
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pixart_cli import io, progress
from pixart_cli.errors import (
    GateFailed,
    InvalidInput,
    PixartError,
    RuntimeFailure,
    SolveFailed,
    Terminated,
    signal_name,
)
from pixart_cli.formats import output
from pixart_cli.models.nightly import HistoryLine, NightlyConfig, NightlyGates, SourceFile
from pixart_cli.nightly import notify, retention
from pixart_cli.nightly.drift import compare, offsets
from pixart_cli.nightly.store import (
    HISTORY,
    LOCK,
    RUN_LINE,
    RUNS,
    NightlyLock,
    accepted_runs,
    append_history,
    current_state,
    disk_bytes,
    read_history,
    repair_current,
    switch_current,
)

log = logging.getLogger(__name__)

# the names this module defines for others (the store's and the drift check's are imported from
# nightly.store and nightly.drift themselves)
__all__ = ["HOOK_ENV", "TREND_NIGHTS", "NightlyOutcome", "clean_partials", "fingerprint",
           "history_tail", "last_replay", "newest_log", "resolve", "run", "stale_reason"]

HOOK_ENV = "PIXART_NIGHTLY_HOOK"
TREND_NIGHTS = 14   # accepted nights in the report's trend plots (this one included)


def _hook(point: str) -> None:
    """Test hook: ``PIXART_NIGHTLY_HOOK=point:kill`` or ``point:sleep:S`` (for crash / overlap tests)."""
    spec = os.environ.get(HOOK_ENV, "")
    for item in filter(None, spec.split(",")):
        name, _, action = item.partition(":")
        if name != point:
            continue
        log.debug("test hook at %s: %s", point, action)
        if action == "kill":
            os.kill(os.getpid(), signal.SIGKILL)
        elif action.startswith("sleep:"):
            output.interruptible_sleep(float(action.split(":", 1)[1]))


# --------------------------------------------------------------------------------------------------
# the run


@dataclass
class NightlyOutcome:
    """What one run did: its history line, run folder, the new result (if any) and news lines."""

    line: HistoryLine
    run_dir: Path | None
    output: Path
    result: Any = None
    news: list[str] = field(default_factory=list)

    @property
    def accepted(self) -> bool:
        return self.line.verdict == "accepted"


def resolve(config_dir: Path, path: str) -> Path:
    """A config path: absolute as given, relative to the config's folder otherwise."""
    p = Path(path).expanduser()
    return p if p.is_absolute() else (config_dir / p)


def newest_log(folder: Path, pattern: str) -> Path:
    """The most recently modified file in ``folder`` matching ``pattern`` (name breaks ties)."""
    if not folder.is_dir():
        raise RuntimeFailure(f"{folder}: log folder does not exist")
    logs = [p for p in folder.glob(pattern) if p.is_file()]
    if not logs:
        raise RuntimeFailure(f"{folder}: no log matches {pattern!r}")
    return max(logs, key=lambda p: (p.stat().st_mtime, p.name))


def fingerprint(path: Path) -> SourceFile:
    """The identity of a log file: its SHA-256 (read in 1 MiB blocks), size and mtime."""
    try:
        st = path.stat()
        digest = hashlib.sha256()
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                digest.update(block)
    except OSError as exc:
        raise RuntimeFailure(f"{path}: cannot read the log: {exc.strerror or exc}") from None
    return SourceFile(path=str(path), sha256=digest.hexdigest(), size=st.st_size,
                      mtime_unix=st.st_mtime,
                      mtime_utc=dt.datetime.fromtimestamp(st.st_mtime, dt.UTC).isoformat())


def last_replay(history: Sequence[HistoryLine]) -> HistoryLine | None:
    """The last accepted or rejected run that recorded the log it replayed (failed runs, stale
    ones included, calibrated nothing and do not count)."""
    for h in reversed(history):
        if h.event == "run" and h.verdict in ("accepted", "rejected") and h.source_file is not None:
            return h
    return None


def stale_reason(history: Sequence[HistoryLine], folder: Path, new: SourceFile) -> str | None:
    """Why ``new`` (the newest log in ``folder``) must not be calibrated again, or None when it is
    new: same content as the last run's log (:func:`last_replay`), or older than it."""
    last = last_replay(history)
    if last is None or last.source_file is None:
        return None
    old = last.source_file
    if new.sha256 != old.sha256 and new.mtime_unix >= old.mtime_unix:
        return None
    return f"no new log in {folder} since {last.date} (newest: {Path(new.path).name})"


def clean_partials(runs: Path, older_than_s: float) -> list[Path]:
    """Remove ``runs/.<stamp>.partial/`` folders left by killed runs whose newest entry is older
    than ``older_than_s`` (the lock's stale-after: no live run can still own them). Returns them."""
    if not runs.is_dir():
        return []
    limit = time.time() - older_than_s
    removed = []
    for folder in sorted(runs.glob(".*.partial")):
        try:
            if folder.is_symlink() or not folder.is_dir():
                continue
            newest = max([folder.stat().st_mtime] + [c.lstat().st_mtime for c in folder.iterdir()])
        except OSError:
            continue
        if newest < limit:
            log.warning("%s: removing the partial folder of a killed run (untouched for %.0f s)",
                        folder, time.time() - newest)
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
    return removed


def _stamp(now: dt.datetime) -> str:
    return now.astimezone(dt.UTC).strftime("%Y-%m-%dT%H%M%SZ")


def _new_run_dir(runs: Path, stamp: str) -> tuple[Path, Path]:
    """(final, partial) folders for a run; a suffix keeps two runs in the same second apart."""
    for k in range(1000):
        name = stamp if k == 0 else f"{stamp}-{k}"
        final, partial = runs / name, runs / f".{name}.partial"
        if final.exists():
            continue
        try:
            runs.mkdir(parents=True, exist_ok=True)
            partial.mkdir()
        except FileExistsError:
            continue
        except OSError as exc:
            raise RuntimeFailure(f"{runs}: cannot create a run folder: {exc.strerror}") from None
        return final, partial
    raise RuntimeFailure(f"{runs}: too many runs named {stamp}")


class _Reject(Exception):
    """A gate failed (internal; becomes a rejected verdict)."""

    def __init__(self, reason: str, failed: list[str]) -> None:
        super().__init__(reason)
        self.reason = reason
        self.failed = failed


def run(config: NightlyConfig, config_dir: Path, *, now: dt.datetime | None = None,
        argv: list[str] | None = None, force: bool = False) -> NightlyOutcome:
    """One nightly run (see the module docstring). Never raises for a rejected calibration: the
    outcome's ``line.verdict`` says accepted / rejected; a failure to run raises RuntimeFailure
    after its history line is written. A replayed log that the last accepted or rejected run
    already used (same SHA-256) or older than it is a failure (``line.stale``) unless ``force``."""
    output = resolve(config_dir, config.output)
    try:
        output.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RuntimeFailure(f"{output}: cannot create the output folder: {exc.strerror}") from None
    started = time.monotonic()
    now = now or dt.datetime.now(dt.UTC)
    with NightlyLock(output / LOCK, config.lock_stale_after_s, config.lock_wait_s) as lock:
        _hook("locked")
        clean_partials(output / RUNS, config.lock_stale_after_s)
        final, partial = _new_run_dir(output / RUNS, _stamp(now))
        line = HistoryLine(schema_version="pixart.nightly-history/1", date=now.isoformat(),
                           verdict="failed", exit_code=1)
        if lock.took_over is not None:
            t = lock.took_over
            line.stale_lock = f"pid {t.get('pid')} on {t.get('host')} since {t.get('started_utc')}"
        outcome = NightlyOutcome(line=line, run_dir=final, output=output)
        error: PixartError | None = None
        try:
            with progress.task("nightly", total=len(PHASES), unit="phases"):
                _pipeline(config, config_dir, output, partial, line, outcome, argv or [], force)
            line.verdict, line.exit_code = "accepted", 0
        except _Reject as rej:
            line.verdict, line.exit_code = "rejected", 4
            line.reason = rej.reason.replace(str(partial), str(final))
            line.failed_gates = rej.failed
        except PixartError as exc:
            line.reason = str(exc).replace(str(partial), str(final))   # name the published folder
            error = RuntimeFailure(line.reason)
        except Exception as exc:  # a bug must still leave a history line and current intact
            log.debug("nightly run failed", exc_info=True)
            line.reason = f"internal error: {type(exc).__name__}: {exc}"
            error = RuntimeFailure(line.reason)
        except KeyboardInterrupt as exc:   # Ctrl-C, SIGTERM: no half run left, a history line, current alone
            _interrupted(partial, output, line, started, signal_name(exc))
            raise
        # publishing, retention, notify and the history line run to their end with SIGINT / SIGTERM
        # held (a signal there would publish a run without its history line, or half switch current);
        # a held signal stops the command afterwards, the line saying the run was finished first
        with _signals_held() as held:
            result = _publish(config, config_dir, output, final, partial, line, outcome, lock, error,
                              started, held)
        if held:
            raise Terminated() if held[0] == signal.SIGTERM else KeyboardInterrupt()
        return result


@contextlib.contextmanager
def _signals_held() -> Iterator[list[int]]:
    """SIGINT and SIGTERM only recorded (in the yielded list) inside the block; handlers restored
    after it. Signals the caller ignores stay ignored; off the main thread nothing is changed."""
    got: list[int] = []

    def note(signum: int, frame: Any) -> None:
        got.append(signum)
    old: dict[int, Any] = {}
    try:
        for s in (signal.SIGINT, signal.SIGTERM):
            h = signal.getsignal(s)
            if h is signal.SIG_IGN or h is None:
                continue
            old[s] = h
            signal.signal(s, note)
    except ValueError:   # not the main thread
        pass
    try:
        yield got
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def _publish(config: NightlyConfig, config_dir: Path, output: Path, final: Path, partial: Path,
             line: HistoryLine, outcome: NightlyOutcome, lock: NightlyLock, error: PixartError | None,
             started: float, held: list[int]) -> NightlyOutcome:
    """The run's folder published (current switched on accept), retention, notify, its history line."""
    line.seconds = round(time.monotonic() - started, 3)
    line.run_dir = os.path.relpath(final, output)
    if line.verdict == "accepted" and not lock.owned():
        line.verdict, line.exit_code = "failed", 1
        line.reason = "the lock was taken over by another run; current not switched"
        error = RuntimeFailure(f"{output / LOCK}: {line.reason}")
    try:
        _finish(partial, final, output, line)
    except (OSError, RuntimeFailure) as exc:   # e.g. `current` is a directory, a full disk
        why = f"cannot publish the run: {getattr(exc, 'strerror', None) or exc}"
        # the run's own failure (a full disk while it ran) stays the reason; publishing second
        line.reason = f"{line.reason}; {why}" if error is not None else f"{output}: {why}"
        line.verdict, line.exit_code = "failed", 1
        error = RuntimeFailure(line.reason)
        if final.exists():
            with contextlib.suppress(OSError, RuntimeFailure):
                io.write_model(final / RUN_LINE, line)
        else:   # never point the history at a folder that is not there; free its space
            shutil.rmtree(partial, ignore_errors=True)
            line.run_dir = None
    if line.run_dir is None:
        outcome.run_dir = None
    _after(config, config_dir, output, final, line)
    if held:
        what = "terminated (SIGTERM)" if held[0] == signal.SIGTERM else "interrupted (SIGINT)"
        note = f"{what} while publishing: the run was finished first"
        line.reason = f"{line.reason}; {note}" if line.reason else note
        if line.run_dir is not None and (final / RUN_LINE).is_file():
            with contextlib.suppress(OSError, RuntimeFailure):
                io.write_model(final / RUN_LINE, line)
    try:
        append_history(output / HISTORY, line)
    except RuntimeFailure as exc:
        if error is None:
            raise
        # the run's failure is what the user must see; the history failure is said after it
        raise RuntimeFailure(f"{error}; and {exc}") from None
    if error is not None:
        raise error
    return outcome


def _interrupted(partial: Path, output: Path, line: HistoryLine, started: float,
                 signame: str = "SIGINT") -> None:
    """An interrupted run (``signame``: the signal): its folder removed, a failed history line (best effort)."""
    shutil.rmtree(partial, ignore_errors=True)
    what = "terminated" if signame == "SIGTERM" else "interrupted"
    line.reason, line.run_dir = f"{what} ({signame}); current left alone", None
    line.seconds = round(time.monotonic() - started, 3)
    with contextlib.suppress(RuntimeFailure):
        append_history(output / HISTORY, line)


def _finish(partial: Path, final: Path, output: Path, line: HistoryLine) -> None:
    """Record the verdict in the run folder, publish the folder, switch current on accept. A
    failed run that left nothing in its folder has no folder: its history line says it all."""
    if line.verdict == "failed" and not any(partial.iterdir()):
        partial.rmdir()
        line.run_dir = None
        return
    line.disk_bytes = disk_bytes(partial)
    io.write_model(partial / RUN_LINE, line)
    os.rename(partial, final)
    io._fsync_dir(final.parent)
    if line.verdict == "accepted":
        _hook("before_switch")
        switch_current(output, final)


def _after(config: NightlyConfig, config_dir: Path, output: Path, final: Path,
           line: HistoryLine) -> None:
    """After publishing: retention (only when this night switched ``current``), then the alert.
    Neither changes the verdict; what they did goes into the line (and the run's run.json)."""
    # the run is published: nothing here may lose its history line (a bug is logged, not raised)
    if line.verdict == "accepted" and current_state(output).run == final.resolve():
        try:
            line.pruned = retention.apply(output, retention.plan(
                output, config.retention, dt.datetime.fromisoformat(line.date)))
        except Exception as exc:
            log.debug("retention failed", exc_info=True)
            log.warning("%s: retention failed: %s: %s", output, type(exc).__name__, exc)
    try:
        line.notify = notify.send(config.notify, line, output, current_state(output).text, config_dir)
    except Exception as exc:   # e.g. a NUL byte in the command
        log.debug("notify failed", exc_info=True)
        line.notify = f"notify failed: {type(exc).__name__}: {exc}"
        log.warning("%s; the verdict stands", line.notify)
    if (line.pruned or line.notify) and line.run_dir is not None and (final / RUN_LINE).is_file():
        with contextlib.suppress(OSError, RuntimeFailure):
            io.write_model(final / RUN_LINE, line)


PHASES = ("capture", "filter", "merge", "job", "solve", "exports")   # the progress line's steps


def _phase(name: str) -> None:
    progress.current().update(PHASES.index(name), status=name)


def _pipeline(config: NightlyConfig, config_dir: Path, output: Path, work: Path, line: HistoryLine,
              outcome: NightlyOutcome, argv: list[str], force: bool = False) -> None:
    """capture -> filter -> merge -> job -> solve -> gates -> drift -> exports, all into ``work``."""
    from pixart_cli.capture import stage as capture
    from pixart_cli.filter import stage as filter
    from pixart_cli.job import stage as job
    from pixart_cli.merge import stage as merge
    from pixart_cli.models.result import Result
    from pixart_cli.models.rig import Rig
    from pixart_cli.solve import stage as solve

    gates = config.gates
    rig = io.read_model(resolve(config_dir, config.rig), Rig)
    line.repaired_current = repair_current(output)
    prev_dir = current_state(output).run     # only ever an accepted, validating run of this store
    previous = None
    if prev_dir is not None:
        previous = io.read_model(prev_dir / "result.json", Result)
        line.previous = os.path.relpath(prev_dir, output)
    raw = work / "raw.json"
    _phase("capture")
    _capture(config, config_dir, output, rig, raw, line, capture, force)
    _hook("after_capture")
    _phase("filter")
    blinks = filter.run(str(raw), rig)
    io.write_model(work / "blinks.json", blinks)
    if not config.keep_raw:
        raw.unlink()
    _phase("merge")
    sets = merge.run([blinks], rig)
    io.write_model(work / "sets.json", sets)
    line.n_presses = len(sets.presses)
    _check_data(sets, rig, gates)

    _phase("job")
    job_dict, data_files = job.build(rig, sets, init_from=previous, data_name="job_data.json")
    io.write_json(work / "job.json", job_dict)
    for name, content in data_files.items():
        io.write_json(work / name, content)
    _phase("solve")
    try:
        result = solve.run(job_dict, work, max_rms_px=gates.max_rms_px, argv=argv,
                           min_observations=gates.min_observations)
    except GateFailed as exc:
        raise _Reject(f"solve: {exc}", ["solve"]) from None
    except SolveFailed as exc:
        raise _Reject(f"solve failed: {exc}", ["solve"]) from None
    io.write_model(work / "result.json", result)
    outcome.result = result
    line.rms_px = result.rms_px
    _hook("after_solve")

    if previous is not None:
        line.cameras = compare(previous.cameras, result.cameras, gates)
    _gates(result, gates)  # a poor solve's drift is not news: judged only after the quality gates
    line.moved = [d.camera for d in line.cameras if d.moved]
    line.intrinsics_changed = [d.camera for d in line.cameras if d.intrinsics_changed]
    if line.repaired_current:
        outcome.news.append(f"current repaired: {line.repaired_current}")
    for text in notify.drift_text(line):
        outcome.news.append(f"{text} since {line.previous}"
                            + (": it may have been knocked" if " moved " in text else ""))
    why = ([f"moved: {', '.join(line.moved)}"] if line.moved else []) + (
        [f"intrinsics changed: {', '.join(line.intrinsics_changed)}"] if line.intrinsics_changed else [])
    if why:
        line.reason = "; ".join(why)
    if gates.max_moved_cameras is not None and len(line.moved) > gates.max_moved_cameras:
        raise _Reject(f"{len(line.moved)} cameras moved ({', '.join(line.moved)}), more than "
                      f"{gates.max_moved_cameras}: the rig itself may have been disturbed",
                      ["max_moved_cameras"])
    _phase("exports")
    _products(config, result, sets, work, _trend(output, result, gates) if config.report else None)


def _trend(output: Path, result: Any, gates: NightlyGates) -> dict[str, list[Any]] | None:
    """Per camera, its position on the last accepted nights relative to ``result`` (each night's
    rig aligned onto it, :func:`nightly.drift.offsets`), this night last at zero: for the
    report's trend plots. None with no earlier accepted night; a run that cannot be read is
    skipped."""
    from pixart_cli.models.result import Result

    rows: dict[str, list[Any]] = {c.name: [] for c in result.cameras}
    for folder in accepted_runs(output, newest=TREND_NIGHTS - 1):
        try:
            old = io.read_model(folder / "result.json", Result)
        except PixartError:
            continue
        for name, (off, sig) in offsets(result.cameras, old.cameras, gates).items():
            rows[name].append((folder.name[:15], [round(float(x), 3) for x in off],
                               [round(float(x), 3) for x in sig]))
    if not any(rows.values()):
        return None
    for cam in result.cameras:
        s = cam.relative_position_sigma_m or cam.position_sigma_m or [0.0] * 3
        rows[cam.name].append(("tonight", [0.0, 0.0, 0.0], [round(1000.0 * x, 3) for x in s]))
    return rows


def _capture(config: NightlyConfig, config_dir: Path, output: Path, rig: Any, raw: Path,
             line: HistoryLine, capture: Any, force: bool) -> None:
    """Replay the newest log (refusing one already used, unless ``force``) or capture live."""
    src = config.source
    if src.log_dir is not None:
        folder = resolve(config_dir, src.log_dir)
        logfile = newest_log(folder, src.pattern)
        line.source = str(logfile)
        line.source_file = fingerprint(logfile)
        try:
            history = read_history(output / HISTORY)
        except (RuntimeFailure, InvalidInput):   # a damaged history: refuse (it says where) unless forced
            if not force:
                raise
            history = []
        stale = stale_reason(history, folder, line.source_file)
        if stale is not None and not force:
            line.stale = True
            raise RuntimeFailure(stale)
        if stale is not None:
            line.forced = True
            log.warning("--force: replaying a log already used: %s", stale)
        log.info("replaying %s", logfile)
        capture.replay(str(logfile), rig, str(raw))
    else:
        assert src.live is not None
        line.source = f"{src.live.interface}:{src.live.channel}"
        log.info("capturing %s for %.0f s", line.source, src.live.duration_s)
        capture.live(interface=src.live.interface, channel=src.live.channel,
                     bitrate=src.live.bitrate or rig.can.bitrate, rig=rig, output=str(raw),
                     duration_s=src.live.duration_s)


def _check_data(sets: Any, rig: Any, gates: NightlyGates) -> None:
    """Reject before solving when some camera has too few board observations."""
    counts = {c.camera_id: 0 for c in rig.cameras}
    for obs in sets.observations:
        if obs.camera_id in counts:
            counts[obs.camera_id] += 1
    names = {c.camera_id: c.name for c in rig.cameras}
    short = [f"{names[k]} {n}" for k, n in counts.items() if n < gates.min_observations]
    if not sets.presses or short:
        raise _Reject(f"too little data: {len(sets.presses)} presses; observations below "
                      f"{gates.min_observations}: {', '.join(short) or 'all cameras'}",
                      ["min_observations"])


def _gates(result: Any, gates: NightlyGates) -> None:
    """The quality gates of a solve (_Reject naming every failed one)."""
    failed: list[str] = []
    why: list[str] = []
    if result.verdict.status != "accepted":
        failed.extend(result.verdict.failed or ["solve"])
        why.append(result.verdict.reason or "the solver rejected it")
    if not result.convergence.success:
        failed.append("converged")
        why.append(f"solver did not converge ({result.convergence.status})")
    if result.rms_px is None or result.rms_px > gates.max_rms_px:
        failed.append("max_rms_px")
        why.append(f"RMS {result.rms_px} px > {gates.max_rms_px} px")
    short = [f"{c.name} {c.n_observations}" for c in result.cameras
             if c.n_observations < gates.min_observations]
    if short:
        failed.append("min_observations")
        why.append(f"observations below {gates.min_observations}: {', '.join(short)}")
    if failed:
        raise _Reject("; ".join(dict.fromkeys(why)), list(dict.fromkeys(failed)))


def _products(config: NightlyConfig, result: Any, sets: Any, work: Path,
              trend: dict[str, list[Any]] | None = None) -> None:
    """Exports (every configured format) and the report (``config.report``). A report that
    cannot be made (PixartError, OSError) is a warning; any other exception is a bug and fails the
    run."""
    if config.export_formats:
        from pixart_cli.export import stage as export

        for fmt in config.export_formats:
            export.run(result, fmt, work / "export" / fmt, result_path=work / "result.json")
    if config.report:
        from pixart_cli.report import stage as report

        try:
            io.write_text_atomic(work / "report.html", report.render(result, sets, trend=trend))
        except (PixartError, OSError) as exc:  # a report is a convenience; it must not block a calibration
            log.warning("%s: report not written: %s", work / "report.html", exc)


def history_tail(output: Path, n: int = 5) -> Iterator[str]:
    """Short human lines for the last ``n`` runs (for ``make nightly``)."""
    for h in read_history(output / HISTORY)[-n:]:
        rms = f"{h.rms_px:.3f} px" if h.rms_px is not None else "-"
        verdict = h.verdict if h.event == "run" else h.event
        text = f"{h.date} {verdict:8s} rms {rms} moved [{', '.join(h.moved)}] {h.run_dir or '-'}"
        yield text + (f": {h.reason}" if h.reason else "")
