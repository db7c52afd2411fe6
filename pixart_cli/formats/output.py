"""How every output is written: one file, a set of files, a folder (docs/contracts.md, "Writes").

The rule for an output path (:func:`target_of`):

- ``-``: standard output;
- a FIFO or a character device (a named pipe, ``/dev/null``, ``/dev/stdout`` on a pipe or a
  terminal): written directly, streamed; the node is never replaced by a regular file;
- a symlink: followed; its final target is replaced atomically (as editors do) and the link stays;
- anything else, a regular file or a new name: written to ``.<name>.<random>.tmp`` in the same
  folder, flushed and fsynced, then ``os.replace``-d over the target (the old file's mode kept).

A failure (a full disk, a file-size limit, a broken pipe) is one RuntimeFailure line naming the
output; the temporary file is removed and the old output is untouched. So is an interrupt
(KeyboardInterrupt). Only a SIGKILL can leave a ``.*.tmp`` name behind, which no reader takes for
an output. :func:`write_set` switches several files that belong together (each one complete
before the first rename, the file naming the others last); :func:`replace_dir` builds a folder
beside the old one and swaps the two in one rename.

``PIXART_WRITE_HOOK=moment:seconds[,...]`` sleeps at a named moment (creating the file
``PIXART_WRITE_HOOK_MARK`` names first) (``tmp``: temporary file
created, nothing in it; ``data``: data written, before the rename; ``set``: every file of a set
written, before the renames; ``rename``: the first file of a set renamed, before the next one,
signals held; ``dir``: a folder built, before the swap; ``swap``: without RENAME_EXCHANGE, the
old folder renamed aside, before the new one takes its name, signals held): the window the
fault-injection tests (tests/test_faults_writers.py) kill a writer in.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import logging
import os
import shutil
import signal
import stat
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import FrameType
from typing import TypeVar

from pixart_cli.errors import RuntimeFailure

log = logging.getLogger(__name__)

STDIO = "-"
HOOK_ENV = "PIXART_WRITE_HOOK"
T = TypeVar("T")


def hook(moment: str) -> None:
    """Sleep at ``moment`` when ``PIXART_WRITE_HOOK`` names it (fault-injection tests only),
    first creating the file ``PIXART_WRITE_HOOK_MARK`` names (the test's signal to kill)."""
    spec = os.environ.get(HOOK_ENV)
    if not spec:
        return
    for item in spec.split(","):
        name, _, seconds = item.partition(":")
        if name == moment:
            mark = os.environ.get(HOOK_ENV + "_MARK")
            if mark:
                Path(mark).write_text(moment)
            interruptible_sleep(float(seconds or 30))


def interruptible_sleep(seconds: float, step: float = 0.05) -> None:
    """``time.sleep`` in short steps: a process-directed signal the kernel hands to another thread
    (OpenBLAS's workers) does not wake the main thread's sleep, and Python runs the handler only
    when the main thread next runs bytecode; a test hook's long sleep would hide a Ctrl-C."""
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        time.sleep(min(step, left))


def failure(target: str | os.PathLike[str], exc: OSError) -> RuntimeFailure:
    """The one line for an output that could not be written."""
    return RuntimeFailure(f"{target}: cannot write: {exc.strerror or exc}")


def target_of(path: str | os.PathLike[str]) -> tuple[str, Path]:
    """How ``path`` is written: ``("stream", path)`` for ``-``, a FIFO or a character device (also
    through a symlink), ``("file", real)`` otherwise, ``real`` being the file to replace (a symlink's final
    target, also a dangling one's). A folder, a socket or a block device -> RuntimeFailure."""
    target = Path(path)
    if str(path) == STDIO:
        return "stream", target
    try:
        st = os.stat(target)   # follows links
    except FileNotFoundError:
        return "file", Path(os.path.realpath(target)) if target.is_symlink() else target
    except OSError as exc:     # a symlink loop, a path through a file
        raise failure(target, exc) from None
    if stat.S_ISFIFO(st.st_mode) or stat.S_ISCHR(st.st_mode):
        return "stream", target
    if stat.S_ISDIR(st.st_mode):
        raise RuntimeFailure(f"{target}: is a directory, expected a file path")
    if not stat.S_ISREG(st.st_mode):
        raise RuntimeFailure(f"{target}: not a regular file, FIFO or character device")
    return "file", Path(os.path.realpath(target)) if target.is_symlink() else target


def target_mode(target: Path) -> int:
    """The mode a rewritten file should have: the old file's, else what open() would give."""
    try:
        return os.stat(target).st_mode & 0o7777
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


def fsync_dir(directory: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _parent(target: Path) -> Path:
    return target.parent if str(target.parent) else Path(".")


def write_stream(target: Path, data: bytes) -> None:
    """Write ``data`` straight into a FIFO or character device (``/dev/full``: ENOSPC), or to
    standard output for ``-``."""
    if str(target) == STDIO:
        try:
            sys.stdout.buffer.write(data)
            sys.stdout.buffer.flush()
        except OSError as exc:
            raise failure("<stdout>", exc) from None
        return
    try:
        with open(target, "wb") as fh:
            fh.write(data)
            fh.flush()
    except OSError as exc:
        raise failure(target, exc) from None


def prepare(target: Path, data: bytes) -> Path:
    """``data`` in a complete, fsynced temporary file beside ``target`` with its future mode;
    returns its path. Any failure or interrupt removes it (RuntimeFailure for an OSError)."""
    directory = _parent(target)
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=directory)
    except OSError as exc:
        raise failure(target, exc) from None
    try:
        os.chmod(tmp, target_mode(target))
        with os.fdopen(fd, "wb") as fh:
            hook("tmp")
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise failure(target, exc) from None
        raise
    return Path(tmp)


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """SIGINT / SIGTERM held back while a set's renames run, then delivered once they are done.

    The main thread's Python handlers are swapped for ones that only note the signal (a mask
    would not do: with another thread alive, the kernel hands the signal to that thread and Python
    still runs the handler in the main thread, between two renames). On leaving, the old handlers
    come back and the first signal noted is raised again, so the command still stops (130 / 143),
    with every rename done. Off the main thread no handler runs here, so nothing is needed."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []

    def note(signum: int, frame: FrameType | None) -> None:
        held.append(signum)

    old: dict[signal.Signals, Callable[[int, FrameType | None], object] | int] = {}
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            handler = signal.getsignal(sig)
            if handler is not None:   # None: installed outside Python, left alone
                old[sig] = handler
                signal.signal(sig, note)
        yield
    finally:
        for sig, was in old.items():
            signal.signal(sig, was)
        if held:
            signal.raise_signal(held[0])


def write_file(path: str | os.PathLike[str], data: bytes) -> None:
    """Write one output by the rule of the module docstring."""
    write_set([(path, data)])


def write_set(files: Sequence[tuple[str | os.PathLike[str], bytes]]) -> None:
    """Write files that belong together (a job and its data files, a result and its residuals):
    every one is complete in a temporary file before the first is renamed over its target; the
    renames then run in order (put the file that names the others last) with SIGINT and SIGTERM
    held, so an interrupt or a failure while writing leaves the old set as it was. A signal that
    comes during the renames is raised once they are all done: the whole new set is in place and
    the command stops (streams of the set are then not written). Streams (FIFO, character device)
    are written directly, in order, after the files' renames."""
    plans = [(*target_of(p), data) for p, data in files]
    temps: list[tuple[Path, Path]] = []
    try:
        for kind, target, data in plans:
            if kind == "file":
                temps.append((prepare(target, data), target))
        hook("data" if len(files) == 1 else "set")
        with _signals_held():
            for i, (tmp, target) in enumerate(temps):
                try:
                    os.replace(tmp, target)
                except OSError as exc:
                    raise failure(target, exc) from None
                if i + 1 < len(temps):
                    hook("rename")
    finally:
        for tmp, _ in temps:
            with contextlib.suppress(OSError):
                os.unlink(tmp)   # only those not renamed are still there
    for directory in dict.fromkeys(_parent(t) for _, t in temps):
        fsync_dir(directory)
    for kind, target, data in plans:
        if kind == "stream":
            write_stream(target, data)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one rename (Linux renameat2 RENAME_EXCHANGE); False when unsupported."""
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _in_place_reason(real: Path, subfolders: Sequence[str]) -> str | None:
    """Why a folder cannot be swapped as a whole (then its files are replaced one by one)."""
    if not real.exists():
        return None
    if os.path.ismount(real):
        return "it is a mount point"
    cwd = Path.cwd().resolve()
    if cwd == real or real in cwd.parents:
        return "it holds the working directory"
    with contextlib.suppress(OSError):
        for entry in os.scandir(real):
            if entry.is_dir(follow_symlinks=False) and entry.name not in subfolders:
                return f"it holds a folder ({entry.name}) this command did not write"
    return None


def _link_foreign(old: Path, new: Path) -> None:
    """Carry over the files of ``old`` that the new folder did not write (hard links; no copy),
    also inside its sub-folders (a multi-format export's ``<format>/``, a folder of the user's
    in one), leaving out temporary names of killed writers."""
    for entry in os.scandir(old):
        dest = new / entry.name
        if entry.name.startswith(".") and entry.name.endswith(".tmp"):
            continue
        if entry.is_dir(follow_symlinks=False):
            if not dest.exists() and not dest.is_symlink():
                dest.mkdir()
                shutil.copystat(entry.path, dest)
            if dest.is_dir() and not dest.is_symlink():
                _link_foreign(Path(entry.path), dest)
            continue
        if dest.exists() or dest.is_symlink():
            continue
        if entry.is_symlink():
            os.symlink(os.readlink(entry.path), dest)
        elif entry.is_file(follow_symlinks=False):
            try:
                os.link(entry.path, dest)
            except OSError:
                shutil.copy2(entry.path, dest)


def replace_dir(path: str | os.PathLike[str], fill: Callable[[Path], T],
                subfolders: Sequence[str] = ()) -> tuple[T, Path]:
    """Build the folder ``path`` anew with ``fill(folder)`` and switch it in as a whole.

    The new folder is filled beside the old one (``.<name>.<random>.tmp``); then the two are
    swapped in one rename and the old one removed, so a kill or a failure at any moment leaves
    either the whole old folder or the whole new one. Files of the old folder the new one lacks are
    carried over (hard links), so files of the user's stay. A symlinked folder: its target is
    replaced. Returns ``(fill's value, the folder fill wrote into)``. When the folder cannot be
    swapped (it holds the working directory or a folder other than ``subfolders``, it is a mount
    point, its parent is not writable), ``fill`` writes into it directly, file by file."""
    target = Path(path)
    real = Path(os.path.realpath(target))
    if real.exists() and not real.is_dir():
        raise RuntimeFailure(f"{target}: not a directory")
    why = _in_place_reason(real, subfolders)
    tmp: Path | None = None
    if why is None:
        try:
            real.parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=f".{real.name}.", suffix=".tmp", dir=real.parent))
        except OSError as exc:
            why = f"cannot create a folder beside it: {exc.strerror or exc}"
    if tmp is None:
        log.debug("%s: files replaced one by one, not the folder as a whole: %s", target, why)
        try:
            real.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RuntimeFailure(f"{target}: cannot create: {exc.strerror or exc}") from None
        return fill(real), real
    built = tmp
    try:
        os.chmod(tmp, (os.stat(real).st_mode & 0o7777) if real.exists() else 0o777 & ~_umask())
        value = fill(tmp)
        if real.exists():
            _link_foreign(real, tmp)
        fsync_dir(tmp)
        hook("dir")
        if not real.exists():
            os.rename(tmp, real)
        elif not _exchange(tmp, real):
            # no RENAME_EXCHANGE (NFS): two renames, signals held between them, and the old
            # folder put back when the second fails, so the target is never missing
            old = Path(f"{tmp}.old")
            with _signals_held():
                os.rename(real, old)
                hook("swap")
                try:
                    os.rename(tmp, real)
                except OSError as exc:
                    try:
                        os.rename(old, real)
                    except OSError:
                        tmp = None   # keep both: the old folder is all the user has
                        raise RuntimeFailure(f"{target}: cannot write: {exc.strerror or exc}; "
                                             f"the old folder is at {old}") from None
                    raise
                tmp = old
        fsync_dir(real.parent)
    except OSError as exc:
        raise failure(target, exc) from None
    finally:
        if tmp is not None and tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)   # the old folder after a swap, else the new one
    return value, built


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask
