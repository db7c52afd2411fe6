"""Log formats: the registry, detection by suffix (``.gz`` included) and python-can's readers.

``candump`` (suffix ``.log``, or any file whose first line looks like candump ``-L``) uses the fast
vectorised parser of :mod:`pixart_cli.capture.candump`; every other format python-can reads by suffix
(``.asc .blf .csv .db .mf4 .trc``) goes through ``can.io``'s reader for that suffix, and
``canutils`` forces python-can's own candump reader (the benchmark's baseline).
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import stat
import tempfile
from collections import deque
from collections.abc import Generator, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pixart_cli import io
from pixart_cli.capture.blfwalk import BlfWalk, walk_stream
from pixart_cli.capture.candump import iter_blocks, looks_like_candump
from pixart_cli.capture.sink import Block, Event
from pixart_cli.errors import InvalidInput, UnsupportedInput

log = logging.getLogger(__name__)

FAST_FORMATS = ("candump",)
"""Formats read by our own parser."""

MESSAGES_PER_BLOCK = 50_000
SNIFF_BYTES = 4096
"""Bytes of a log's first line looked at to recognise candump -L in a file without a known suffix."""

BlockIter = Generator[tuple[Block, list[Event], int], None, None]


def python_can_formats() -> dict[str, Any]:
    """python-can's reader classes by format name (its suffix without the dot), plus ``canutils``."""
    from can.io.player import MESSAGE_READERS

    out: dict[str, Any] = {suffix.lstrip("."): cls for suffix, cls in MESSAGE_READERS.items()
                           if suffix != ".log"}
    out["canutils"] = MESSAGE_READERS[".log"]
    return out


def format_names() -> list[str]:
    """Every value ``--format`` accepts."""
    return sorted({*FAST_FORMATS, *python_can_formats()})


def detect_format(path: str, fmt: str | None) -> str:
    """The format name for ``path`` (``fmt`` overrides); UnsupportedInput when unknown."""
    name = io.display_name(path)
    if fmt is not None:
        if fmt not in format_names():
            raise UnsupportedInput(f"{name}: unknown log format {fmt!r}, choose one of "
                                   f"{', '.join(format_names())}")
        return fmt
    if path == io.STDIO:
        return "candump"
    suffixes = [s.lower() for s in Path(path).suffixes]
    if suffixes and suffixes[-1] == ".gz":
        suffixes = suffixes[:-1]
    suffix = suffixes[-1] if suffixes else ""
    if suffix == ".log":
        return "candump"
    readers = python_can_formats()
    if suffix.lstrip(".") in readers and suffix:
        return suffix.lstrip(".")
    if _sniff_candump(path):
        return "candump"
    raise UnsupportedInput(f"{name}: unknown log format {suffix or '(no suffix)'!r}; use --format, "
                           f"one of {', '.join(format_names())}")


def _sniff_candump(path: str) -> bool:
    try:
        with io.open_binary(path) as fh:   # the first line only, and not much of it
            line = fh.readline(SNIFF_BYTES)
            return bool(line.strip()) and looks_like_candump(line)
    except (OSError, EOFError, InvalidInput):
        return False
    return False


class LogPosition:
    """How far a log has been read, for a progress bar: the input :func:`iter_log` opened
    (``source``; None for a format python-can reads itself), its size as stored (None for a pipe)
    and the bytes of it read so far."""

    def __init__(self) -> None:
        self.source: Any = None

    @property
    def size_bytes(self) -> int | None:
        return None if self.source is None else self.source.size_bytes

    def read_bytes(self) -> int:
        return 0 if self.source is None else int(self.source.raw_bytes_read)


def iter_log(path: str, fmt: str, position: LogPosition | None = None) -> BlockIter:
    """Blocks of frames from a log file of format ``fmt`` (see :func:`detect_format`);
    ``position`` is kept up to date for a candump log read from a regular file."""
    name = io.display_name(path)
    if fmt == "candump":
        with io.open_input(path) as src, io.gzip_errors(path):
            if position is not None:
                position.source = src
            try:
                yield from iter_blocks(src.stream)
            except (OSError, EOFError, ValueError) as exc:
                raise InvalidInput(f"{name}: cannot read as a candump log: {exc}") from None
        return
    yield from _iter_python_can(path, fmt)


def unit(fmt: str) -> str:
    """What a log's places are counted in: ``line`` for text formats, ``message`` for the others."""
    if fmt == "candump":
        return "line"
    from can.io.generic import TextIOMessageReader

    return "line" if issubclass(python_can_formats()[fmt], TextIOMessageReader) else "message"


class _LineFeed:
    """The text file a python-can text reader iterates: lines counted as they are handed out.

    python-can's text readers stop at the first line they cannot parse (the generator is dead).
    To skip that line and go on, a new reader is started on the same feed, which first hands out
    ``again`` (the lines before the log's first message: its header, so the new reader knows the
    base, the start time and the columns as the first one did), then the lines after the bad one."""

    def __init__(self, fh: Any) -> None:
        self.fh = fh
        self.lineno = 0
        self.again: deque[str] = deque()
        self.head: list[str] | None = []   # lines read until the first message (None: known)
        self.header: list[str] = []

    def __iter__(self) -> _LineFeed:
        return self

    def __next__(self) -> str:
        if self.again:
            return self.again.popleft()
        line = self.fh.readline()
        if not line:
            raise StopIteration
        self.lineno += 1
        if self.head is not None:
            self.head.append(line)
        return str(line)

    def header_known(self) -> None:
        """The first message (or the first bad line) is the last line read: the lines before it
        are the header."""
        if self.head is not None:
            self.header = self.head[:-1]
            self.head = None

    def close(self) -> None:
        """The handle belongs to whoever opened it (python-can's reader calls this at its end)."""


class _ReaderWarnings(logging.Handler):
    """python-can's readers log (not raise) some lines they drop (trc: 'Failed to parse message'):
    each becomes a malformed line at the feed's current line instead of a line on stderr."""

    def __init__(self, feed: _LineFeed | None, fmt: str) -> None:
        super().__init__(logging.WARNING)
        self.feed, self.fmt = feed, fmt
        self.events: list[Event] = []

    def emit(self, record: logging.LogRecord) -> None:
        where = self.feed.lineno if self.feed is not None else 0
        self.events.append(Event(where, "malformed", f"python-can's {self.fmt} reader: {record.getMessage()[:80]}"))


def _is_regular(path: str) -> bool:
    try:
        return stat.S_ISREG(os.stat(path).st_mode)
    except OSError:
        return False


def _open_reader(path: str, fmt: str, stack: contextlib.ExitStack
                 ) -> tuple[Any, Any, _LineFeed | None, BlfWalk | None]:
    """(a function making a reader on a file, the first reader, the line feed of a text format,
    the BLF walk of a blf log). The log is read from one handle (:func:`pixart_cli.io.open_text` /
    :func:`pixart_cli.io.open_binary`, entered on ``stack``), which takes its SHA-256 as it is read,
    so a FIFO or ``<(...)`` gives what the file gives. Only sqlite (``db``), which needs a path,
    is given the path of a regular file; a piped or gzip ``db`` (and a piped mf4, which must seek)
    is first copied from that one handle into a temporary file."""
    from can.io.generic import TextIOMessageReader

    name = io.display_name(path)
    reader_cls = python_can_formats()[fmt]
    kwargs: dict[str, Any] = {"relative_timestamp": False} if fmt == "asc" else {}
    text = issubclass(reader_cls, TextIOMessageReader)

    def make(source: Any) -> Any:
        return reader_cls(source, **kwargs)

    try:
        if text:
            feed = _LineFeed(stack.enter_context(io.open_text(path)))
            return make, make(feed), feed, None
        if fmt == "db":
            if _is_regular(path) and not io.is_gzip(path):
                return make, make(path), None, None
            spool = stack.enter_context(tempfile.NamedTemporaryFile(prefix="pixart-log-", suffix=".db"))
            with io.open_binary(path) as fh:
                shutil.copyfileobj(fh, spool, 1 << 20)
            spool.flush()
            return make, make(spool.name), None, None
        if fmt != "blf" and _is_regular(path) and not io.is_gzip(path):   # a reader that may seek (mf4)
            return make, make(path), None, None
        fh = stack.enter_context(io.open_binary(path))
        if fmt == "blf":
            walk = BlfWalk(fh)
            return make, make(walk), None, walk
        scratch = stack.enter_context(tempfile.TemporaryFile(prefix="pixart-log-"))
        shutil.copyfileobj(fh, scratch, 1 << 20)
        scratch.seek(0)
        return make, make(scratch), None, None
    except (ImportError, NotImplementedError) as exc:
        raise UnsupportedInput(f"{name}: format {fmt} needs a package that is not installed: {exc}") from None
    except InvalidInput:
        raise
    except Exception as exc:  # python-can raises many kinds for a bad file
        raise InvalidInput(f"{name}: cannot read as a {fmt} log: {type(exc).__name__}: {exc}") from None


def _messages(path: str, fmt: str, make: Any, reader: Any, feed: _LineFeed | None
              ) -> Iterator[tuple[Any, int] | Event]:
    """python-can's messages with their place (line of a text log, else message number), and an
    Event for each line its reader fails on (text logs: the line is skipped, a new reader goes on
    after it; other formats: the read ends there, InvalidInput)."""
    name = io.display_name(path)
    count = 0
    last_bad = -1
    it = iter(reader)
    while True:
        try:
            msg = next(it)
        except StopIteration:
            return
        except (InvalidInput, GeneratorExit):
            raise
        except Exception as exc:
            why = f"{type(exc).__name__}: {exc}"[:120]
            if feed is None:
                raise InvalidInput(f"{name}: message {count + 1}: cannot read as a {fmt} log: {why}") from None
            bad = feed.lineno
            if bad == last_bad or feed.again:  # nothing new was read: the header itself is bad
                raise InvalidInput(f"{name}: line {bad}: cannot read as a {fmt} log: {why}") from None
            last_bad = bad
            feed.header_known()
            yield Event(bad, "malformed", f"python-can's {fmt} reader cannot read the line: {why}")
            feed.again = deque(feed.header)
            it = iter(make(feed))
            continue
        count += 1
        if feed is None:
            yield msg, count
        else:
            feed.header_known()
            yield msg, feed.lineno


def _iter_python_can(path: str, fmt: str) -> BlockIter:
    name = io.display_name(path)
    if path == io.STDIO:
        raise UnsupportedInput(f"{name}: format {fmt} cannot be read from stdin; pass a file")
    if not Path(path).exists():
        raise InvalidInput(f"{name}: no such file")
    stack = contextlib.ExitStack()
    try:
        make, reader, feed, walk = _open_reader(path, fmt, stack)
    except BaseException:
        stack.close()
        raise
    warnings = _ReaderWarnings(feed, fmt)
    can_log = logging.getLogger("can.io")
    can_log.addHandler(warnings)
    propagate, can_log.propagate = can_log.propagate, False
    messages = 0
    done = 0   # lines (text) or messages counted so far

    def cut(batch: list[Any], where: list[int], events: list[Event]) -> tuple[Block, list[Event], int]:
        nonlocal done
        events = sorted(events + warnings.events, key=lambda e: e.where)
        warnings.events = []
        block, more = messages_to_block(batch, 1, where=where)
        events = sorted(events + more, key=lambda e: e.where) if more else events
        now = feed.lineno if feed is not None else messages
        n, done = now - done, now
        return block, events, n

    try:
        with reader:
            batch: list[Any] = []
            where: list[int] = []
            events: list[Event] = []
            for item in _messages(path, fmt, make, reader, feed):
                if isinstance(item, Event):
                    events.append(item)
                    continue
                batch.append(item[0])
                where.append(item[1])
                messages += 1
                if len(batch) >= MESSAGES_PER_BLOCK:
                    yield cut(batch, where, events)
                    batch, where, events = [], [], []
            if batch or events or warnings.events:
                yield cut(batch, where, events)
        # what the reader left unread is read too: the log's digest (and the BLF walk) need its end
        if walk is not None:
            walk.drain()
        elif feed is not None:
            while feed.fh.read(1 << 20):
                pass
    except (InvalidInput, GeneratorExit):
        raise
    except Exception as exc:
        raise InvalidInput(f"{name}: message {messages + 1}: cannot read as a {fmt} log: "
                           f"{type(exc).__name__}: {exc}") from None
    finally:
        can_log.removeHandler(warnings)
        can_log.propagate = propagate
        stack.close()
    read_any = (feed.lineno > 0 if feed is not None else walk.total > 0 if walk is not None
                else _is_regular(path) and Path(path).stat().st_size > 0)
    if messages == 0 and read_any:
        raise InvalidInput(f"{name}: python-can's {fmt} reader found no CAN message in it "
                           f"(not a {fmt} log?)")
    if fmt == "blf":
        cut_at = walk.verdict() if walk is not None else None
        if cut_at is not None:
            yield Block.empty(), [Event(messages + 1, "truncated", f"truncated: {cut_at}; the capture holds the "
                                                                  f"{messages} messages before the cut")], 0


def blf_truncation(path: str) -> str | None:
    """Why the BLF ``path`` (``.gz`` too) is truncated, or None when it is whole
    (:mod:`pixart_cli.capture.blfwalk`; a replay walks the bytes its reader reads instead)."""
    with io.open_binary(path) as fh:
        return walk_stream(fh)


def messages_to_block(msgs: list[Any], first: int, t_now: float | None = None,
                      where: Sequence[int] | None = None) -> tuple[Block, list[Event]]:
    """python-can Messages -> a Block of standard data frames and Events for the rest.

    ``first`` is the 1-based number of the first message (``where``: each message's own place, a
    line of a text log, instead); ``t_now`` replaces missing timestamps."""
    t: list[float] = []
    ids: list[int] = []
    dlc: list[int] = []
    data: list[bytes] = []
    kept: list[int] = []
    events: list[Event] = []
    places = range(first, first + len(msgs)) if where is None else where
    for k, msg in zip(places, msgs, strict=True):
        if msg.is_error_frame:
            events.append(Event(k, "error", "error frame"))
        elif msg.is_remote_frame:
            events.append(Event(k, "remote", f"remote frame {msg.arbitration_id:03X}"))
        elif msg.is_fd:
            events.append(Event(k, "fd", f"CAN FD frame {msg.arbitration_id:03X}"))
        elif msg.is_extended_id:
            events.append(Event(k, "extended", f"extended id {msg.arbitration_id:08X}",
                                int(msg.arbitration_id)))
        else:
            payload = bytes(msg.data or b"")
            if len(payload) > 8 or msg.dlc != len(payload):
                events.append(Event(k, "malformed", f"id {msg.arbitration_id:03X}: DLC {msg.dlc} with "
                                                    f"{len(payload)} data bytes"))
                continue
            t.append(float(msg.timestamp) if msg.timestamp or t_now is None else t_now)
            ids.append(int(msg.arbitration_id))
            dlc.append(len(payload))
            data.append(payload.ljust(8, b"\0"))
            kept.append(k)
    n = len(t)
    arr = np.frombuffer(b"".join(data), dtype=np.uint8).reshape(n, 8) if n else np.zeros((0, 8), np.uint8)
    block = Block(np.asarray(t, dtype=np.float64), np.asarray(ids, dtype=np.int64),
                  np.asarray(dlc, dtype=np.int64), arr, np.asarray(kept, dtype=np.int64))
    return block, events
