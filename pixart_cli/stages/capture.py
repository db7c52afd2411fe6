"""Stage ``capture``: CAN frames (a log file or a live bus) in, a capture file (JSON Lines) out.

``replay`` reads a log (candump ``-L`` through the fast vectorised parser, any python-can format
through its reader); ``live`` records a bus (see :mod:`pixart_cli.capture.live`). Both decode with
the rig's CAN mapping, keep every valid frame, count everything else, and return the trailer they
wrote. The file layout is described in :mod:`pixart_cli.models.capture`.
"""

from __future__ import annotations

import itertools
import logging
import queue
import threading
import time
from collections.abc import Callable, Generator, Iterator
from typing import Any

from pixart_cli import __version__, io, protocol
from pixart_cli.capture.live import ProgressInfo, live
from pixart_cli.capture.logs import detect_format, iter_log
from pixart_cli.capture.sink import Sink, Tally
from pixart_cli.capturefile import CaptureWriter
from pixart_cli.errors import PixartError
from pixart_cli.models.capture import CAPTURE_VERSION, CaptureHeader, CaptureTrailer
from pixart_cli.models.rig import Rig

log = logging.getLogger(__name__)

__all__ = ["replay", "live", "make_header", "ProgressInfo", "CHUNK_FRAMES"]

CHUNK_FRAMES = 65_536
"""Frames per chunk line when replaying a log."""


def make_header(source: dict[str, Any], rig: Rig | None, start_time_s: float | None,
                argv: list[str] | None = None) -> CaptureHeader:
    """The header line for a capture from ``source`` decoded with ``rig`` (None: default mapping)."""
    return CaptureHeader(
        schema_version=CAPTURE_VERSION, type="header", source=source, rig=rig,
        base_id=rig.can.base_id if rig is not None else protocol.Mapping().base_id,
        absent_rule=rig.can.absent_rule if rig is not None else "y1023",
        start_time_s=start_time_s, tool_version=__version__, argv=list(argv or []),
    )


def replay(source: str, rig: Rig | None, output: str, *, strict: bool = False, fmt: str | None = None,
           argv: list[str] | None = None, on_progress: Callable[[ProgressInfo], None] | None = None,
           chunk_frames: int = CHUNK_FRAMES) -> CaptureTrailer:
    """Replay the log ``source`` into the capture file ``output``; returns the trailer written.

    Raises UnsupportedInput for an unknown format, InvalidInput for an unreadable log or (``strict``)
    the first frame or line that is not a valid classical frame; the file then still ends with a
    trailer (``stop_reason`` ``invalid``)."""
    name = io.display_name(source)
    fmt = detect_format(source, fmt)
    blocks = _prefetch(iter_log(source, fmt))
    first = next(blocks, None)
    start = float(first[0].t_s[0]) if first is not None and len(first[0]) else None
    src = {"kind": "log", "path": name, "format": fmt, "sha256": io.sha256_file(source)}
    tally = Tally(name=name, unit="line" if fmt == "candump" else "message", strict=strict)
    writer = CaptureWriter(output, make_header(src, rig, start, argv), fsync=False)
    sink = Sink(writer, rig, tally)
    lines = 0
    t0 = time.monotonic()
    trailer: CaptureTrailer | None = None
    try:
        for block, events, n in itertools.chain([first] if first is not None else [], blocks):
            sink.add(block, events)
            lines += n
            if sink.pending >= chunk_frames:
                sink.flush()
            if on_progress is not None:
                on_progress(ProgressInfo(sink.frames, time.monotonic() - t0, dict(sink.health_counts())))
        sink.finish()
        trailer = sink.trailer("end", lines=lines)
    except PixartError as exc:
        trailer = sink.trailer("invalid", lines=lines, error=str(exc))
        raise
    except KeyboardInterrupt:
        trailer = sink.trailer("signal", lines=lines)
        raise
    finally:
        blocks.close()
        sink.finish()
        if trailer is not None:  # an internal error leaves a file without trailer ("interrupted")
            writer.write_trailer(trailer)
        writer.close()
    log.info("%s: %d frames, %d lines", name, trailer.frames, lines)
    return trailer


_END = object()


def _prefetch(items: Iterator[Any], depth: int = 2) -> Generator[Any, None, None]:
    """Run ``items`` (reading and parsing the log) in a thread, ``depth`` blocks ahead, so parsing
    overlaps decoding and writing (numpy releases the GIL in its loops: ~20 % faster on 2 cores).
    Exceptions are re-raised here; closing the generator stops the thread."""
    q: queue.Queue[Any] = queue.Queue(maxsize=depth)
    halt = threading.Event()

    def run() -> None:
        try:
            for item in items:
                while not halt.is_set():
                    try:
                        q.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if halt.is_set():
                    return
            q.put(_END)
        except BaseException as exc:  # handed to the consumer, which re-raises it
            q.put(exc)

    thread = threading.Thread(target=run, name="pixart-replay-parse", daemon=True)
    thread.start()
    try:
        while True:
            item = q.get()
            if item is _END:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        halt.set()
        thread.join(timeout=5)
