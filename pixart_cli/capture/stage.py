"""Stage ``capture``: CAN frames (a log file or a live bus) in, a capture file (JSON Lines) out.

``replay`` reads a log (candump ``-L`` through the fast vectorised parser, any python-can format
through its reader); ``live`` records a bus (see :mod:`pixart_cli.capture.live`). Both decode with
the rig's CAN mapping, keep every valid frame, count everything else, and return the trailer they
wrote. The file layout is described in :mod:`pixart_cli.models.capture`.
"""

from __future__ import annotations

import itertools
import logging
import signal
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from pixart_cli import __version__, io, protocol
from pixart_cli.capture.candump import iter_blocks as candump_blocks
from pixart_cli.capture.ids import id_mismatch
from pixart_cli.capture.logs import LogPosition, detect_format, iter_log
from pixart_cli.capture.logs import unit as log_unit
from pixart_cli.capture.sink import Block, ProgressInfo, Sink, Tally
from pixart_cli.capture.slcan import BusGone
from pixart_cli.errors import Interrupted, PixartError, RuntimeFailure
from pixart_cli.formats import source as _source
from pixart_cli.formats.capture import CaptureWriter
from pixart_cli.formats.source import is_regular
from pixart_cli.models.capture import CAPTURE_VERSION, CaptureHeader, CaptureTrailer
from pixart_cli.models.rig import Rig

log = logging.getLogger(__name__)

__all__ = ["replay", "StopRequest", "StopNow", "live", "id_mismatch", "make_header", "ProgressInfo", "CHUNK_FRAMES",
           "log_blocks", "open_bus", "Block", "BusGone"]

CHUNK_FRAMES = 65_536
"""Frames per chunk line when replaying a log."""

SHA256_ROOM = len('"' + "0" * 64 + '"') - len("null")
"""Spaces kept in a piped log's header line for its SHA-256 (a 64-digit string instead of null)."""

MAX_WAIT_CHUNKS = 2
"""Chunks a replay may buffer while the log's hash (needed for the header) is still computed."""


def make_header(source: dict[str, Any], rig: Rig | None, start_time_s: float | None,
                argv: list[str] | None = None) -> CaptureHeader:
    """The header line for a capture from ``source`` decoded with ``rig`` (None: default mapping)."""
    return CaptureHeader(
        schema_version=CAPTURE_VERSION, type="header", source=source, rig=rig,
        base_id=rig.can.base_id if rig is not None else protocol.Mapping().base_id,
        absent_rule=rig.can.absent_rule if rig is not None else "y1023",
        start_time_s=start_time_s, tool_version=__version__, argv=list(argv or []),
    )


class StopNow(BaseException):
    """Raised by a signal handler into a replay blocked reading its log (see
    :meth:`StopRequest.blocked_reading`); the replay ends as for a stop seen between blocks. A
    BaseException, as KeyboardInterrupt: the readers' ``except Exception`` (python-can's, and
    ours that turn a reader's failure into a malformed line) must not take it for a bad line."""


#: the code that waits for the log's bytes: the candump reader (its loop, the read, the parse of a
#: block), and every read of the input under any reader (formats/source.py: the open of a FIFO, the
#: gzip sniff, each read of a python-can format's handle). None of them touches the capture file.
_READING = (candump_blocks.__code__, _source._Source._fh_read.__code__, _source._open_raw.__code__)


class StopRequest(threading.Event):
    """A stop asked for from outside a replay: a signal handler calls :meth:`request` with the
    signal's number; the replay looks at it after each block of the log. A replay waiting for a
    quiet pipe would only see it with the next data: the handler then raises :class:`StopNow`."""

    signum: int | None = None

    def request(self, signum: int) -> None:
        self.signum = int(signum)
        self.set()

    @staticmethod
    def blocked_reading(frame: Any) -> bool:
        """True when the signal came while the log is being read (:data:`_READING`: the
        candump reader, or the open / a read of the input under any format) in ``frame`` or a
        frame it called: raising StopNow there leaves nothing half done."""
        for _ in range(64):
            if frame is None:
                return False
            if frame.f_code in _READING:
                return True
            frame = frame.f_back
        return False


def replay(source: str, rig: Rig | None, output: str, *, strict: bool = False, fmt: str | None = None,
           argv: list[str] | None = None, on_progress: Callable[[ProgressInfo], None] | None = None,
           chunk_frames: int = CHUNK_FRAMES, stop: StopRequest | None = None) -> CaptureTrailer:
    """Replay the log ``source`` into the capture file ``output``; returns the trailer written.

    Raises UnsupportedInput for an unknown format, InvalidInput for an unreadable log or (``strict``)
    the first frame or line that is not a valid classical frame; the file then still ends with a
    trailer (``stop_reason`` ``invalid``). When ``stop`` is set (a signal) the replay ends after
    the block being read: the frames so far are written with a trailer (``stop_reason``
    ``signal``, ``error`` saying where the log was left), it replaces the output as a complete
    one does, and Interrupted is raised (exit 128 + the signal's number). A truncated log (a BLF
    cut short) ends ``truncated``, with a warning."""
    name = io.display_name(source)
    try:
        fmt = detect_format(source, fmt)   # may sniff the first line of a FIFO (and wait for it)
    except StopNow:
        sig = signal.Signals(stop.signum if stop is not None and stop.signum else signal.SIGINT)
        raise Interrupted(f"interrupted by {sig.name} before the first line of {name} was read (its "
                          f"format unknown): {io.output_name(output)} not written", int(sig)) from None
    # the log's SHA-256 (for the header) is computed in a thread while the first blocks are parsed
    # and decoded (hashlib releases the GIL, so on two cores it costs little wall time); the file is
    # opened, header first, when the first chunk is due. A pipe (FIFO, <(...)) cannot be read twice:
    # its digest is the one taken while the log is read (formats/source.py), known at its end, so
    # the header is written with room for it and rewritten in place before the file is committed
    digest: list[str | None] = [None]
    piped = source != io.STDIO and not is_regular(source)

    def hash_log() -> None:
        digest[0] = io.sha256_file(source)

    hasher = threading.Thread(target=hash_log, name="pixart-sha256", daemon=True)
    hasher.start()
    where = LogPosition()
    blocks = iter_log(source, fmt, where)
    stopped_first: StopNow | None = None
    try:
        first = next(blocks, None)  # an unreadable log fails here, before any file is written
    except StopNow as exc:      # stopped while waiting for the first block (a quiet FIFO): the
        first, stopped_first = None, exc   # capture has no frame, its trailer says signal (below)
    start = float(first[0].t_s[0]) if first is not None and len(first[0]) else None
    tally = Tally(name=name, unit=log_unit(fmt), strict=strict)
    sink = Sink(None, rig, tally)

    def open_writer() -> CaptureWriter:
        if sink.writer is None:
            hasher.join()
            src = {"kind": "log", "path": name, "format": fmt, "sha256": digest[0]}
            sink.writer = CaptureWriter(output, make_header(src, rig, start, argv), fsync=False,
                                        background_sync=True, atomic=True,
                                        header_room=SHA256_ROOM if piped and digest[0] is None else 0)
        return sink.writer

    def fill_digest() -> None:
        """The header of a piped log gets the digest taken while it was read (read to its end)."""
        if not piped or digest[0] is not None or sink.writer is None:
            return
        digest[0] = io.sha256_file(source)
        if digest[0] is not None:
            src = {"kind": "log", "path": name, "format": fmt, "sha256": digest[0]}
            if not sink.writer.rewrite_header(make_header(src, rig, start, argv)):
                log.info("%s: the header of %s cannot be rewritten: its source.sha256 stays null",
                         name, io.output_name(output))

    lines = 0
    t0 = time.monotonic()
    trailer: CaptureTrailer | None = None
    keep = False   # the new file replaces the output only when complete (also --strict's invalid)
    try:
        if stopped_first is not None:
            raise stopped_first
        for block, events, n in itertools.chain([first] if first is not None else [], blocks):
            sink.add(block, events)
            lines += n
            # a chunk is due; while the hash is still running (and at most MAX_WAIT_CHUNKS are
            # buffered) keep decoding, then write what is buffered as chunks of >= chunk_frames
            if sink.pending >= chunk_frames and (sink.writer is not None or not hasher.is_alive()
                                                 or sink.pending >= MAX_WAIT_CHUNKS * chunk_frames):
                open_writer()
                sink.flush(chunk_frames)
            if on_progress is not None:
                on_progress(ProgressInfo(sink.frames, time.monotonic() - t0, dict(sink.health_counts()),
                                         where.read_bytes(), where.size_bytes))
            if stop is not None and stop.is_set():
                raise _interrupted(stop.signum, sink.frames, lines, tally.unit, name, output)
        open_writer()
        sink.flush(chunk_frames)
        fill_digest()
        trailer = sink.trailer("end", lines=lines)
        keep = True
    except Interrupted as exc:   # a stop asked for: what was read is the capture, marked as such
        trailer = sink.trailer("signal", lines=lines, error=str(exc))
        keep = True
        raise
    except StopNow:              # the same, asked for while the log's reader waited for data
        stopped = _interrupted(stop.signum if stop is not None else None, sink.frames, lines,
                               tally.unit, name, output)
        trailer = sink.trailer("signal", lines=lines, error=str(stopped))
        keep = True
        raise stopped from None
    except PixartError as exc:
        trailer = sink.trailer("invalid", lines=lines, error=str(exc))
        keep = not isinstance(exc, RuntimeFailure)   # a failed write (full disk) keeps the old file
        raise
    except KeyboardInterrupt:   # an abrupt stop (a second signal): the old output stays
        trailer = sink.trailer("signal", lines=lines, error=str(_interrupted(
            signal.SIGINT, sink.frames, lines, tally.unit, name, output)))
        raise
    finally:
        try:
            blocks.close()
        except StopNow:   # a first signal while the reader closes its input: the stop asked for
            pass
        try:
            writer = open_writer()
            sink.flush(chunk_frames)
            if trailer is not None:  # an internal error or an interrupt keeps the old output
                writer.write_trailer(trailer)
        except BaseException:
            keep = False
            raise
        finally:
            if sink.writer is not None:
                sink.writer.close(commit=keep)
    log.info("%s: %d frames, %d lines", name, trailer.frames, lines)
    return trailer


def _interrupted(signum: int | None, frames: int, lines: int, unit: str, name: str,
                 output: str) -> Interrupted:
    """The one-line error of a replay stopped by signal ``signum`` after ``frames`` frames."""
    sig = signal.Signals(signum or signal.SIGINT)
    return Interrupted(f"interrupted by {sig.name} after {frames} frames ({lines} {unit}s of {name} read): "
                       f"{io.output_name(output)} holds them, trailer stop_reason signal; the log was not "
                       f"replayed to its end", int(sig))


def log_blocks(source: str, fmt: str | None = None) -> Iterator[Block]:
    """The kept frames of a CAN log, block by block, read as :func:`replay` reads them (for stages
    that consume frames themselves, e.g. track). UnsupportedInput / InvalidInput as replay."""
    for block, _events, _n in iter_log(source, detect_format(source, fmt)):
        yield block


def open_bus(interface: str, channel: str | None, rig: Rig | None, *, bitrate: int | None = None,
             slcan_reader: str = "chunked", bus_kwargs: dict[str, Any] | None = None) -> Any:
    """A live frame source opened as :func:`live` opens it: ``read_raw(timeout)`` (raises
    :class:`BusGone` when the bus goes), ``decode(raw) -> (Block, events)``, ``close()``. Raises
    RuntimeFailure when it cannot be opened."""
    from pixart_cli.capture import live as live_mod
    from pixart_cli.errors import RuntimeFailure

    try:
        return live_mod.open_source(interface, channel, rig, bitrate, slcan_reader, True, dict(bus_kwargs or {}))
    except BusGone as exc:
        raise RuntimeFailure(str(exc)) from None


def live(*args: Any, **kwargs: Any) -> CaptureTrailer:
    """Capture a live bus into a capture file: :func:`pixart_cli.capture.live.live`, same arguments
    (interface, channel, rig, output, bitrate=, duration_s=, max_frames=, strict=, reconnect=,
    slcan_reader=, stop=, ...). Imported on first use, so a replay does not load the live readers."""
    from pixart_cli.capture import live as live_mod

    return live_mod.live(*args, **kwargs)
