"""Unattended recalibration: ``stages.nightly.run(config, config_dir) -> NightlyOutcome``.

One run: capture (replay of the newest log, or a live bus for a while) -> filter -> merge -> job
(initialised from the last accepted calibration) -> solve, then the gates (RMS, observations per
camera, moves against the last accepted calibration). An accepted run moves the ``current`` symlink
atomically to its dated folder; a rejected or failed one leaves ``current`` alone. Every run appends
one line to ``history.jsonl``. A lock file serialises runs. Layout and rules: docs/nightly_localize.md.

Drift judgement: the two sets of camera poses are related by a rigid motion (each solve fixes its
reference frame only through soft pose priors), which is fitted robustly (leave-one-out, then a refit
on the cameras that agree) by weighted Kabsch on camera positions and orientation axes. Each camera's
remaining change is measured in mm and deg and in combined sigmas of the two solves: their
relative (gauge-free) pose sigmas, which the solve computes with the common rigid motion of the
whole rig removed (calib/relative.py), combined as sqrt(sigma_old^2 + sigma_new^2) per axis.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import fcntl
import hashlib
import importlib.util
import logging
import os
import shutil
import signal
import socket
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from scipy.spatial.transform import Rotation

from pixart_cli import io
from pixart_cli.errors import GateFailed, PixartError, RuntimeFailure, SolveFailed
from pixart_cli.models.nightly import (
    CameraDrift,
    HistoryLine,
    NightlyConfig,
    NightlyGates,
    SourceFile,
)
from pixart_cli.models.result import ResultCamera

log = logging.getLogger(__name__)

HISTORY = "history.jsonl"
LOCK = "nightly.lock"
CURRENT = "current"
RUNS = "runs"
RUN_LINE = "run.json"   # a run folder's own history line
HOOK_ENV = "PIXART_NIGHTLY_HOOK"


# --------------------------------------------------------------------------------------------------
# drift: robust rigid alignment of two calibrations and a per-camera judgement


@dataclass
class PoseSet:
    """Camera poses of one calibration: ``names`` (N,), positions ``p`` (N, 3) m, rotations ``R``
    (N, 3, 3) (camera to reference), per-axis sigmas ``sp`` (N, 3) m and ``sr`` (N, 3) rad along /
    about the reference axes, relative to the rig where the result gives them (:func:`pose_set`),
    0 where it gives none."""

    names: list[str]
    p: np.ndarray
    R: np.ndarray
    sp: np.ndarray
    sr: np.ndarray


def pose_set(cameras: Sequence[ResultCamera]) -> PoseSet:
    """The poses and per-axis sigmas of a result's cameras. The sigmas are the cameras' relative
    ones (``relative_position_sigma_m`` / ``relative_rotation_sigma_rad``: the pose uncertainty
    with the common rigid motion of the whole rig removed, computed by the solve), since the
    drift is judged after a rigid alignment; a camera without them (a result written before they
    existed) falls back to its absolute sigmas, which are larger (more conservative)."""
    names, ps, Rs, sps, srs = [], [], [], [], []
    for cam in cameras:
        T = np.asarray(cam.T_ref_cam, dtype=float)
        names.append(cam.name)
        ps.append(T[:3, 3])
        Rs.append(T[:3, :3])
        if cam.relative_position_sigma_m is not None and cam.relative_rotation_sigma_rad is not None:
            sd = np.r_[cam.relative_position_sigma_m, cam.relative_rotation_sigma_rad]
        elif cam.pose_covariance is not None:
            sd = np.sqrt(np.clip(np.diag(np.asarray(cam.pose_covariance, dtype=float)), 0.0, None))
        else:
            sd = np.r_[cam.position_sigma_m or [0.0] * 3, cam.rotation_sigma_rad or [0.0] * 3]
        sd = np.asarray(sd, dtype=float)
        sps.append(sd[:3])
        srs.append(sd[3:])
    return PoseSet(names, np.array(ps).reshape(-1, 3), np.array(Rs).reshape(-1, 3, 3),
                   np.array(sps).reshape(-1, 3), np.array(srs).reshape(-1, 3))


def kabsch(a: np.ndarray, b: np.ndarray, Ra: np.ndarray, Rb: np.ndarray, wp: np.ndarray,
           wr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigid (R, t) minimising sum wp |b - (R a + t)|^2 + sum wr |Rb - R Ra|_F^2.

    ``a``, ``b`` (N, 3) positions, ``Ra``, ``Rb`` (N, 3, 3) orientations, weights (N,).
    """
    w = wp / wp.sum()
    ca, cb = w @ a, w @ b
    H = ((a - ca) * wp[:, None]).T @ (b - cb) + np.einsum("n,nij,nkj->ik", wr, Ra, Rb)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    return R, cb - R @ ca


def _residuals(old: PoseSet, new: PoseSet, R: np.ndarray, t: np.ndarray,
               gates: NightlyGates) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per camera: aligned position change (N,) m, rotation change (N,) rad, significance (N,)."""
    dp = new.p - (old.p @ R.T + t)
    dR = np.einsum("nij,nkj->nik", new.R, R @ old.R)  # R_new (R R_old)^T
    dr = Rotation.from_matrix(dR).as_rotvec().reshape(-1, 3)
    floor_p, floor_r = gates.sigma_floor_mm / 1000.0, np.radians(gates.sigma_floor_deg)
    sp = np.maximum(np.hypot(old.sp, new.sp), floor_p)
    sr = np.maximum(np.hypot(old.sr, new.sr), floor_r)
    sig = np.maximum(np.linalg.norm(dp / sp, axis=1), np.linalg.norm(dr / sr, axis=1))
    return np.linalg.norm(dp, axis=1), np.linalg.norm(dr, axis=1), sig


def _weights(old: PoseSet, new: PoseSet, gates: NightlyGates) -> tuple[np.ndarray, np.ndarray]:
    floor_p, floor_r = gates.sigma_floor_mm / 1000.0, np.radians(gates.sigma_floor_deg)
    vp = np.maximum(np.mean(old.sp**2 + new.sp**2, axis=1), floor_p**2)
    vr = np.maximum(np.mean(old.sr**2 + new.sr**2, axis=1), floor_r**2)
    return 1.0 / vp, 0.5 / vr


def compare(old_cams: Sequence[ResultCamera], new_cams: Sequence[ResultCamera],
            gates: NightlyGates) -> list[CameraDrift]:
    """Per camera drift between two calibrations, after a rigid alignment robust to one moved camera.

    Only cameras present in both are judged (by name). With one common camera no alignment is
    fitted (the priors anchor both frames); with two, a plain fit (it cannot tell which moved);
    with three or more, the leave-one-out fit whose included cameras agree best, then refits on
    the cameras below ``gates.drift_sigmas`` until the set is stable. Each camera's change is
    judged against the combined relative sigmas of the two solves (:func:`pose_set`): a solve whose
    frame is anchored only loosely has large absolute sigmas that say nothing about one camera
    moving against the others.
    """
    by_new = {c.name: c for c in new_cams}
    common = [c for c in old_cams if c.name in by_new]
    if not common:
        return []
    old = pose_set(common)
    new = pose_set([by_new[c.name] for c in common])
    n = len(common)
    wp, wr = _weights(old, new, gates)
    inl = np.ones(n, dtype=bool)
    if n == 1:
        R, t = np.eye(3), np.zeros(3)
    elif n == 2:
        R, t = kabsch(old.p, new.p, old.R, new.R, wp, wr)
    else:
        best: tuple[float, int] | None = None
        for k in range(n):
            m = np.arange(n) != k
            Rk, tk = kabsch(old.p[m], new.p[m], old.R[m], new.R[m], wp[m], wr[m])
            sig = _residuals(old, new, Rk, tk, gates)[2]
            cost = float(np.sum(sig[m] ** 2))
            if best is None or cost < best[0]:
                best = (cost, k)
        assert best is not None
        inl = np.arange(n) != best[1]
        for _ in range(5):
            R, t = kabsch(old.p[inl], new.p[inl], old.R[inl], new.R[inl], wp[inl], wr[inl])
            sig = _residuals(old, new, R, t, gates)[2]
            nxt = sig < gates.drift_sigmas
            if nxt.sum() < 2:
                break
            if np.array_equal(nxt, inl):
                break
            inl = nxt
        R, t = kabsch(old.p[inl], new.p[inl], old.R[inl], new.R[inl], wp[inl], wr[inl])
    dpos, drot, sig = _residuals(old, new, R, t, gates)
    out = []
    for i, cam in enumerate(common):
        mm, deg = float(dpos[i] * 1000.0), float(np.degrees(drot[i]))
        moved = bool(sig[i] >= gates.drift_sigmas and (mm > gates.drift_mm or deg > gates.drift_deg))
        out.append(CameraDrift(camera=cam.name, drift_mm=round(mm, 3), drift_deg=round(deg, 4),
                               significance=round(float(sig[i]), 2), moved=moved,
                               in_alignment=bool(inl[i])))
    return out


# --------------------------------------------------------------------------------------------------
# lock


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class NightlyLock:
    """An exclusive ``fcntl.flock`` on ``path`` whose content names the holder (pid, host, time).

    A lock whose holder died is free at once (the kernel drops a dead process's flock); the
    content it left is reported as a stale lock taken over. A lock still held but stale (its pid
    is dead on this host, or it is older than ``stale_after_s``) is broken: the file is unlinked
    and a new one locked; the old holder then no longer owns the path (:meth:`owned` is false)
    and must not commit.
    """

    def __init__(self, path: Path, stale_after_s: float, wait_s: float = 0.0) -> None:
        self.path = path
        self.stale_after_s = stale_after_s
        self.wait_s = wait_s
        self.fd: int | None = None
        self.took_over: dict[str, Any] | None = None

    def _read(self, fd: int) -> dict[str, Any] | None:
        try:
            data = os.pread(fd, 4096, 0)
            info = orjson.loads(data) if data.strip() else None
        except (OSError, orjson.JSONDecodeError):
            return None
        return info if isinstance(info, dict) else None

    def _stale(self, info: dict[str, Any] | None) -> str | None:
        if info is None:
            return None
        age = time.time() - float(info.get("started_unix", time.time()))
        pid = int(info.get("pid", 0) or 0)
        if info.get("host") == socket.gethostname() and pid > 0 and not _pid_alive(pid):
            return f"its pid {pid} is dead"
        if age > self.stale_after_s:
            return f"it is {age:.0f} s old (stale after {self.stale_after_s:.0f} s)"
        return None

    def acquire(self) -> NightlyLock:
        """Take the lock, waiting up to ``wait_s``; RuntimeFailure naming the holder otherwise."""
        deadline = time.monotonic() + self.wait_s
        self.path.parent.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                info = self._read(fd)
                why = self._stale(info)
                os.close(fd)
                if why is not None:
                    log.warning("%s: taking over a stale lock held by pid %s on %s since %s: %s",
                                self.path, info and info.get("pid"), info and info.get("host"),
                                info and info.get("started_utc"), why)
                    self.took_over = info
                    with contextlib.suppress(FileNotFoundError):
                        os.unlink(self.path)
                    continue
                if time.monotonic() < deadline:
                    time.sleep(0.2)
                    continue
                holder = (f"pid {info.get('pid')} on {info.get('host')} since {info.get('started_utc')}"
                          if info else "another process")
                raise RuntimeFailure(
                    f"{self.path}: another nightly run holds the lock ({holder})") from None
            # locked; make sure the path still names the file we locked (a breaker may have unlinked it)
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            left = self._read(fd)
            if left is not None:
                log.warning("%s: previous run (pid %s on %s since %s) did not finish; lock taken over",
                            self.path, left.get("pid"), left.get("host"), left.get("started_utc"))
                self.took_over = left
            now = time.time()
            content = {"pid": os.getpid(), "host": socket.gethostname(), "started_unix": now,
                       "started_utc": dt.datetime.fromtimestamp(now, dt.UTC).isoformat()}
            os.ftruncate(fd, 0)
            os.pwrite(fd, orjson.dumps(content) + b"\n", 0)
            os.fsync(fd)
            self.fd = fd
            return self

    def owned(self) -> bool:
        """True while the lock path still names the file this process locked."""
        if self.fd is None:
            return False
        try:
            return os.stat(self.path).st_ino == os.fstat(self.fd).st_ino
        except FileNotFoundError:
            return False

    def release(self) -> None:
        """Clear the content (a clean finish) and unlock."""
        if self.fd is None:
            return
        with contextlib.suppress(OSError):
            if self.owned():
                os.ftruncate(self.fd, 0)
                os.fsync(self.fd)
        os.close(self.fd)
        self.fd = None

    def __enter__(self) -> NightlyLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


# --------------------------------------------------------------------------------------------------
# history and current pointer


def append_history(path: Path, line: HistoryLine) -> None:
    """Append one JSON line and flush + fsync it (the caller holds the lock)."""
    data = orjson.dumps(line.model_dump(mode="json")) + b"\n"
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError as exc:
        raise RuntimeFailure(f"{path}: cannot append: {exc.strerror or exc}") from None


def read_history(path: Path) -> list[HistoryLine]:
    """Every complete line of a history file (a torn last line from a killed writer is skipped)."""
    if not path.exists():
        return []
    raw = path.read_bytes().split(b"\n")
    out = []
    for i, text in enumerate(raw, start=1):
        if not text.strip():
            continue
        try:
            obj = orjson.loads(text)
        except orjson.JSONDecodeError:
            if i == len(raw):
                break
            raise RuntimeFailure(f"{path}: line {i}: not valid JSON") from None
        out.append(io.validate(HistoryLine, obj, f"{path}: line {i}"))
    return out


def switch_current(output: Path, run_dir: Path) -> None:
    """Point ``output/current`` at ``run_dir`` atomically (a relative symlink swapped by os.replace)."""
    target = os.path.relpath(run_dir, output)
    tmp = output / f".{CURRENT}.{os.getpid()}.tmp"
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)
    os.symlink(target, tmp)
    os.replace(tmp, output / CURRENT)
    io._fsync_dir(output)


def current_run(output: Path) -> Path | None:
    """The run folder ``current`` points at, or None when there is none (or it is dangling)."""
    link = output / CURRENT
    if not link.exists():
        return None
    return link.resolve()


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
            time.sleep(float(action.split(":", 1)[1]))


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
        if h.verdict in ("accepted", "rejected") and h.source_file is not None:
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
        line.seconds = round(time.monotonic() - started, 3)
        line.run_dir = os.path.relpath(final, output)
        if line.verdict == "accepted" and not lock.owned():
            line.verdict, line.exit_code = "failed", 1
            line.reason = "the lock was taken over by another run; current not switched"
            error = RuntimeFailure(f"{output / LOCK}: {line.reason}")
        try:
            _finish(partial, final, output, line)
        except (OSError, RuntimeFailure) as exc:   # e.g. `current` is a directory, a full disk
            line.verdict, line.exit_code = "failed", 1
            line.reason = f"{output}: cannot publish the run: {getattr(exc, 'strerror', None) or exc}"
            error = RuntimeFailure(line.reason)
            with contextlib.suppress(OSError, RuntimeFailure):
                io.write_model((final if final.exists() else partial) / RUN_LINE, line)
        if line.run_dir is None:
            outcome.run_dir = None
        append_history(output / HISTORY, line)
        if error is not None:
            raise error
        return outcome


def _finish(partial: Path, final: Path, output: Path, line: HistoryLine) -> None:
    """Record the verdict in the run folder, publish the folder, switch current on accept. A
    failed run that left nothing in its folder has no folder: its history line says it all."""
    if line.verdict == "failed" and not any(partial.iterdir()):
        partial.rmdir()
        line.run_dir = None
        return
    io.write_model(partial / RUN_LINE, line)
    os.rename(partial, final)
    io._fsync_dir(final.parent)
    if line.verdict == "accepted":
        _hook("before_switch")
        switch_current(output, final)


def _pipeline(config: NightlyConfig, config_dir: Path, output: Path, work: Path, line: HistoryLine,
              outcome: NightlyOutcome, argv: list[str], force: bool = False) -> None:
    """capture -> filter -> merge -> job -> solve -> gates -> drift -> exports, all into ``work``."""
    from pixart_cli.models.result import Result
    from pixart_cli.models.rig import Rig
    from pixart_cli.stages import capture, filter, job, merge, solve

    gates = config.gates
    rig = io.read_model(resolve(config_dir, config.rig), Rig)
    prev_dir = current_run(output)
    previous = None
    if prev_dir is not None and (prev_dir / "result.json").exists():
        previous = io.read_model(prev_dir / "result.json", Result)
        line.previous = os.path.relpath(prev_dir, output)
    raw = work / "raw.json"
    _capture(config, config_dir, output, rig, raw, line, capture, force)
    _hook("after_capture")
    blinks = filter.run(str(raw), rig)
    io.write_model(work / "blinks.json", blinks)
    if not config.keep_raw:
        raw.unlink()
    sets = merge.run([blinks], rig)
    io.write_model(work / "sets.json", sets)
    line.n_presses = len(sets.presses)
    _check_data(sets, rig, gates)

    job_dict, data_files = job.build(rig, sets, init_from=previous, data_name="job_data.json")
    io.write_json(work / "job.json", job_dict)
    for name, content in data_files.items():
        io.write_json(work / name, content)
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
    for d in line.cameras:
        if d.moved:
            outcome.news.append(f"camera {d.camera} moved {d.drift_mm:.1f} mm / {d.drift_deg:.2f} deg "
                                f"({d.significance:.1f} sigma) since {line.previous}: it may have "
                                "been knocked")
    if line.moved:
        line.reason = "moved: " + ", ".join(line.moved)
    if gates.max_moved_cameras is not None and len(line.moved) > gates.max_moved_cameras:
        raise _Reject(f"{len(line.moved)} cameras moved ({', '.join(line.moved)}), more than "
                      f"{gates.max_moved_cameras}: the rig itself may have been disturbed",
                      ["max_moved_cameras"])
    _products(config, result, sets, work)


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
        except RuntimeFailure:   # a damaged history: refuse (it says where) unless forced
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


def _products(config: NightlyConfig, result: Any, sets: Any, work: Path) -> None:
    """Exports (every configured format) and the report (when the report stage exists)."""
    if config.export_formats:
        from pixart_cli.stages import export

        for fmt in config.export_formats:
            export.run(result, fmt, work / "export" / fmt)
    if config.report and importlib.util.find_spec("pixart_cli.stages.report") is not None:
        from pixart_cli.stages import report

        try:
            io.write_text_atomic(work / "report.html", report.render(result, sets))
        except Exception as exc:  # a report is a convenience; it must not block a calibration
            log.warning("report not written: %s", exc)


def history_tail(output: Path, n: int = 5) -> Iterator[str]:
    """Short human lines for the last ``n`` runs (for ``make nightly``)."""
    for h in read_history(output / HISTORY)[-n:]:
        rms = f"{h.rms_px:.3f} px" if h.rms_px is not None else "-"
        text = f"{h.date} {h.verdict:8s} rms {rms} moved [{', '.join(h.moved)}] {h.run_dir or '-'}"
        yield text + (f": {h.reason}" if h.reason else "")
