"""The nightly output folder's shared state: the lock, ``history.jsonl`` and the ``current`` pointer.

``nightly.lock`` is an ``fcntl.flock`` whose content names the holder (:class:`NightlyLock`);
``history.jsonl`` gets one line a run, appended with an fsync under the lock (:func:`append_history`,
:func:`read_history`); ``current`` is a relative symlink to the last accepted run folder, swapped
atomically (:func:`switch_current`). Used by ``nightly.stage``; layout in docs/nightly_localize.md.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import fcntl
import logging
import os
import socket
import time
from pathlib import Path
from typing import Any

import orjson

from pixart_cli import io
from pixart_cli.errors import RuntimeFailure
from pixart_cli.models.nightly import HistoryLine

log = logging.getLogger(__name__)

HISTORY = "history.jsonl"
LOCK = "nightly.lock"
CURRENT = "current"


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
    """Every complete line of a history file, [] when there is none (a torn last line from a
    killed writer is skipped with a warning: :func:`pixart_cli.io.read_json_lines`). A damaged
    line elsewhere -> InvalidInput naming the file and line."""
    if not path.exists():
        return []
    return io.read_json_lines(path, HistoryLine)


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
