"""The nightly output folder's shared state: the lock, ``history.jsonl`` and the ``current`` pointer.

``nightly.lock`` is an ``fcntl.flock`` whose content names the holder (:class:`NightlyLock`);
``history.jsonl`` gets one line a run, appended with an fsync under the lock (:func:`append_history`,
:func:`read_history`); ``current`` is a relative symlink to the last accepted run folder, swapped
atomically, with the pointer file ``current.txt`` beside it (:func:`switch_current`). A ``current``
that names anything but an accepted, validating run folder of this store is never used
(:func:`current_state`) and is repaired to the last accepted run (:func:`repair_current`). Used by ``nightly.stage``; layout in docs/nightly_localize.md.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import fcntl
import logging
import math
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import orjson

from pixart_cli import io
from pixart_cli.errors import PixartError, RuntimeFailure
from pixart_cli.models.nightly import HistoryLine

log = logging.getLogger(__name__)

HISTORY = "history.jsonl"
LOCK = "nightly.lock"
CURRENT = "current"
CURRENT_FILE = "current.txt"   # the pointer file beside the symlink (filesystems without symlinks)
RUNS = "runs"
RUN_LINE = "run.json"          # a run folder's own history line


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


def _number(value: Any) -> float | None:
    """A lock file's number, None when it is not a finite number (a hand-edited or damaged lock)."""
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        return None
    try:
        number = float(value)
    except (ValueError, OverflowError):
        return None
    return number if math.isfinite(number) and abs(number) < 2 ** 62 else None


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
        started = _number(info.get("started_unix"))
        age = 0.0 if started is None else time.time() - started
        pid = int(_number(info.get("pid")) or 0)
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
            try:
                os.ftruncate(fd, 0)
                os.pwrite(fd, orjson.dumps(content) + b"\n", 0)
                os.fsync(fd)
            except OSError as exc:   # a full disk: the flock still holds; the run will say why it fails
                log.warning("%s: cannot record the holder: %s", self.path, exc.strerror or exc)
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
        fd = os.open(path, os.O_RDWR | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            data = _mend_torn_tail(fd, path) + data
            os.write(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError as exc:
        raise RuntimeFailure(f"{path}: cannot append: {exc.strerror or exc}") from None


def _mend_torn_tail(fd: int, path: Path) -> bytes:
    """Before an append: a last line cut short by a killed or disk-full writer (no newline, not
    valid JSON) is cut off with a warning, so that the new line does not join it into a damaged
    line in the middle that every later read refuses. Returns the bytes to write first (a newline
    when the last line is whole but lacks its newline)."""
    size = os.fstat(fd).st_size
    if size == 0 or os.pread(fd, 1, size - 1) == b"\n":
        return b""
    start = max(0, size - (1 << 20))
    tail = os.pread(fd, size - start, start)
    cut = tail.rfind(b"\n")
    fragment = tail[cut + 1:]
    try:
        orjson.loads(fragment)
    except orjson.JSONDecodeError:
        if cut < 0 and start > 0:      # a last "line" of more than 1 MiB: leave it to the reader
            return b"\n"
        log.warning("%s: torn last line (%d bytes, no newline) removed before appending", path,
                    len(fragment))
        os.ftruncate(fd, start + cut + 1)
        return b""
    return b"\n"


def read_history(path: Path) -> list[HistoryLine]:
    """Every complete line of a history file, [] when there is none (a torn last line from a
    killed writer is skipped with a warning: :func:`pixart_cli.io.read_json_lines`). A damaged
    line elsewhere -> InvalidInput naming the file and line."""
    if not path.exists():
        return []
    return io.read_json_lines(path, HistoryLine)


def switch_current(output: Path, run_dir: Path) -> None:
    """Point ``output/current`` at ``run_dir`` atomically: a relative symlink swapped in by
    os.replace, then the pointer file ``current.txt`` (``runs/<stamp>``, atomic) beside it for
    filesystems without symlinks (there the symlink is skipped with a debug note)."""
    target = os.path.relpath(run_dir, output)
    tmp = output / f".{CURRENT}.{os.getpid()}.tmp"
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)
    link = output / CURRENT
    try:
        os.symlink(target, tmp)
    except OSError as exc:   # no symlinks here (FAT, some SMB shares): the pointer file only
        log.debug("%s: no symlink (%s); using %s", link, exc.strerror or exc, CURRENT_FILE)
        if link.is_symlink():
            os.unlink(link)
    else:
        os.replace(tmp, link)
    io.write_text_atomic(output / CURRENT_FILE, target + "\n")
    io._fsync_dir(output)


def current_target(output: Path) -> tuple[str | None, str | None]:
    """What ``current`` names (the symlink's text, else the pointer file's line) and a problem
    with the pointer itself (a real file or folder named ``current``), without following it."""
    link = output / CURRENT
    if link.is_symlink():
        return os.readlink(link), None
    if link.exists():
        return None, f"{link} is not a symlink"
    pointer = output / CURRENT_FILE
    if pointer.is_file():
        try:
            text = pointer.read_text(encoding="utf-8").strip()
        except (OSError, UnicodeDecodeError) as exc:
            return None, f"{pointer}: unreadable: {exc}"
        return (text or None), (None if text else f"{pointer} is empty")
    return None, None


def current_run(output: Path) -> Path | None:
    """The run folder ``current`` names (symlink, else the pointer file), resolved, or None when
    there is none or it is dangling. Not checked: :func:`current_state` says whether it is usable."""
    text, _ = current_target(output)
    if text is None:
        return None
    path = (output / text).resolve()
    return path if path.exists() else None


def check_run(output: Path, run: Path) -> str | None:
    """Why ``run`` cannot be the current calibration, or None when it can: it must be a folder
    directly in ``output/runs/`` (after resolving links: nothing outside the store), not a partial
    one, whose ``run.json`` says accepted and whose ``result.json`` validates and says accepted."""
    from pixart_cli.models.result import Result

    runs = (output / RUNS).resolve()
    real = run.resolve()
    if real.parent != runs:
        return f"{real} is not a run folder of {runs}"
    if real.name.startswith(".") or not real.is_dir():
        return f"{real} is not a published run folder"
    try:
        line = io.read_model(real / RUN_LINE, HistoryLine)
        result = io.read_model(real / "result.json", Result)
    except PixartError as exc:
        return str(exc)
    if line.verdict != "accepted" or line.event != "run":
        return f"{real / RUN_LINE}: the run was {line.verdict}, not accepted"
    if result.verdict.status != "accepted":
        return f"{real / 'result.json'}: verdict {result.verdict.status}, not accepted"
    return None


@dataclass
class CurrentState:
    """``current`` as found: the text it names, the run folder (only when usable) and the problem."""

    text: str | None
    run: Path | None
    problem: str | None


def current_state(output: Path) -> CurrentState:
    """Whether ``current`` names a usable calibration (:func:`check_run`); a missing one is no
    problem (a new store), a dangling, foreign or non-accepted one is."""
    text, problem = current_target(output)
    if problem is not None or text is None:
        return CurrentState(text, None, problem)
    problem = check_run(output, output / text)
    return CurrentState(text, None if problem else (output / text).resolve(), problem)


def run_folders(output: Path) -> list[tuple[Path, HistoryLine | None]]:
    """Every published run folder (oldest first, by its line's date then name) with its run.json
    line (None when it has none or it does not validate)."""
    runs = output / RUNS
    if not runs.is_dir():
        return []
    out = []
    for folder in runs.iterdir():
        if folder.name.startswith(".") or folder.is_symlink() or not folder.is_dir():
            continue
        try:
            line: HistoryLine | None = io.read_model(folder / RUN_LINE, HistoryLine)
        except PixartError:
            line = None
        out.append((folder, line))
    return sorted(out, key=lambda x: (_date_key(x[1]), _name_key(x[0].name)))


def _date_key(line: HistoryLine | None) -> str:
    if line is None:
        return ""
    try:
        return dt.datetime.fromisoformat(line.date.replace("Z", "+00:00")).astimezone(dt.UTC).isoformat()
    except ValueError:
        return line.date


def _name_key(name: str) -> tuple[str, int]:
    stamp, sep, k = name.rpartition("-")
    return (stamp, int(k)) if sep and k.isdigit() and stamp.endswith("Z") else (name, 0)


def accepted_runs(output: Path, newest: int | None = None) -> list[Path]:
    """The run folders usable as the current calibration (:func:`check_run`), oldest first; with
    ``newest``, only that many of the newest ones (the older ones' result.json is not read)."""
    found: list[Path] = []
    for folder, line in reversed(run_folders(output)):
        if newest is not None and len(found) >= newest:
            break
        if line is not None and line.verdict == "accepted" and check_run(output, folder) is None:
            found.append(folder)
    return found[::-1]


def repair_current(output: Path) -> str | None:
    """Make ``current`` usable when it is not (:func:`current_state`): point it at the last
    accepted, validating run, or remove it when there is none. Returns the note for the history
    (None: nothing to repair). A real file or folder named ``current`` is refused (RuntimeFailure):
    it is not ours to delete."""
    state = current_state(output)
    if state.problem is None:
        return None
    link = output / CURRENT
    if link.exists() and not link.is_symlink():
        raise RuntimeFailure(f"{link}: not a symlink (a file or folder put there by hand); move it "
                             f"away, then `pixart nightly --use RUN` or let the next night set it")
    what = f"current named {state.text!r}: {state.problem}" if state.text else state.problem
    good = accepted_runs(output, newest=1)
    if good:
        switch_current(output, good[-1])
        note = f"{what}; repaired to {os.path.relpath(good[-1], output)}"
    else:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(link)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(output / CURRENT_FILE)
        io._fsync_dir(output)
        note = f"{what}; removed (no accepted run to point at)"
    log.warning("%s: %s", output, note)
    return note


def disk_bytes(path: Path) -> int:
    """Bytes of the files under ``path`` (sizes, links not followed; 0 when it does not exist)."""
    if path.is_symlink() or not path.exists():
        return 0
    if not path.is_dir():
        return path.lstat().st_size
    total = 0
    for root, dirs, files in os.walk(path):
        for name in files + [d for d in dirs if os.path.islink(os.path.join(root, d))]:
            with contextlib.suppress(OSError):
                total += os.lstat(os.path.join(root, name)).st_size
    return total
