"""Live capture: read a bus until a duration, a frame count or a stop request; flush every second.

A source is either a python-can bus (any interface of its registry; ``can_filters`` from the rig's
id range on interfaces that filter in the kernel or the adaptor) or, for ``slcan`` with the default
``chunked`` reader, :class:`pixart_cli.capture.slcan.ChunkedSlcan`. Frames are decoded and written by
:class:`pixart_cli.capture.sink.Sink`; a chunk line is written at least every ``flush_s`` seconds,
so a killed capture loses at most that much. A bus that fails mid-capture ends the file with a
trailer (``stop_reason`` ``bus_error``) and raises RuntimeFailure, unless ``reconnect`` is set, in
which case the bus is reopened with a growing delay.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

from pixart_cli import __version__, io, protocol
from pixart_cli.capture import SLCAN_READERS
from pixart_cli.capture.logs import messages_to_block
from pixart_cli.capture.sink import Block, Event, ProgressInfo, Sink, Tally
from pixart_cli.capture.slcan import BusGone, ChunkedSlcan
from pixart_cli.errors import PixartError, RuntimeFailure, UsageError
from pixart_cli.formats.capture import CaptureWriter
from pixart_cli.models.capture import CAPTURE_VERSION, CaptureHeader, CaptureTrailer
from pixart_cli.models.rig import Rig

log = logging.getLogger(__name__)

FILTER_INTERFACES = frozenset({"socketcan", "kvaser", "pcan", "vector", "ixxat", "neovi", "systec"})
"""Interfaces whose ``can_filters`` run in the kernel or the adaptor (others would filter in Python,
which saves nothing and hides ids missing from the rig)."""

BACKOFF_S = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
READ_TIMEOUT_S = 0.05
MAX_BATCH = 8192
BATCH_WAIT_S = 0.02


def kernel_filters(rig: Rig | None) -> list[dict[str, Any]]:
    """python-can ``can_filters`` passing exactly the ids decoded as cameras for ``rig``."""
    base = rig.can.base_id if rig is not None else protocol.Mapping().base_id
    n_cam = 16 if rig is None else max(16, max(c.camera_id for c in rig.cameras) + 1)
    hi = min(base + protocol.decode_id_count(n_cam) - 1, 0x7FF)
    return [{"can_id": i, "can_mask": m, "extended": False} for i, m in protocol.id_mask_filters(base, hi)]


class PythonCanSource:
    """Any python-can bus, read in batches."""

    def __init__(self, interface: str, channel: str | None, bitrate: int | None,
                 can_filters: list[dict[str, Any]] | None, **kwargs: Any) -> None:
        import can

        args: dict[str, Any] = {"interface": interface, "channel": channel, **kwargs}
        if bitrate is not None:
            args["bitrate"] = bitrate
        if can_filters:
            args["can_filters"] = can_filters
        try:
            self.bus = can.Bus(**args)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise BusGone(f"cannot open {interface} {channel}: {exc}") from None
        self.count = 0

    def read_raw(self, timeout: float) -> list[Any] | None:
        """A batch of python-can Messages (None when none came within ``timeout`` s)."""
        import can

        msgs: list[Any] = []
        deadline = time.monotonic() + timeout
        try:
            msg = self.bus.recv(timeout)
            while msg is not None:
                msgs.append(msg)
                if len(msgs) >= MAX_BATCH or time.monotonic() > deadline:
                    break
                msg = self.bus.recv(0)
        except (can.CanError, OSError) as exc:
            if not msgs:
                raise BusGone(str(exc)) from None
            log.debug("bus error after %d messages of a batch: %s", len(msgs), exc)
        return msgs or None

    def decode(self, msgs: list[Any] | None) -> tuple[Block, list[Event]]:
        if not msgs:
            return Block.empty(), []
        block, events = messages_to_block(msgs, self.count + 1, t_now=time.time())
        self.count += len(msgs)
        return block, events

    def decode_many(self, batches: list[list[Any]]) -> tuple[Block, list[Event]]:
        return self.decode([m for batch in batches for m in batch])

    def read(self, timeout: float) -> tuple[Block, list[Event]]:
        return self.decode(self.read_raw(timeout))

    min_interval_s = 0.0

    def close(self) -> None:
        try:
            self.bus.shutdown()
        except Exception as exc:  # closing a dead bus may fail in many ways
            log.debug("bus shutdown: %s", exc)


def open_source(interface: str, channel: str | None, rig: Rig | None, bitrate: int | None,
                slcan_reader: str, use_filters: bool, bus_kwargs: dict[str, Any]) -> Any:
    """Open the frame source (raises BusGone when it cannot be opened)."""
    if interface == "slcan" and slcan_reader == "chunked":
        if not channel:
            raise UsageError("--interface slcan needs --channel (a serial port such as /dev/ttyACM0)")
        return ChunkedSlcan(channel, bitrate=bitrate, **bus_kwargs)
    filters = kernel_filters(rig) if use_filters and interface in FILTER_INTERFACES else None
    return PythonCanSource(interface, channel, bitrate, filters, **bus_kwargs)


def live(interface: str, channel: str | None, rig: Rig | None, output: str, *,
         bitrate: int | None = None, duration_s: float | None = None, max_frames: int | None = None,
         strict: bool = False, reconnect: bool = False, slcan_reader: str = "chunked",
         stop: threading.Event | None = None, on_progress: Callable[[ProgressInfo], None] | None = None,
         flush_s: float = 1.0, bus_kwargs: dict[str, Any] | None = None, argv: list[str] | None = None,
         use_filters: bool = True) -> CaptureTrailer:
    """Capture a live bus into ``output`` until ``duration_s``, ``max_frames`` frames or ``stop``.

    Returns the trailer written. Raises RuntimeFailure when the bus cannot be opened (no file is
    written) or fails mid-capture without ``reconnect`` (the file holds every frame received)."""
    if slcan_reader not in SLCAN_READERS:
        raise UsageError(f"unknown slcan reader {slcan_reader!r}, choose one of {', '.join(SLCAN_READERS)}")
    kwargs = dict(bus_kwargs or {})
    stop = stop or threading.Event()

    def _open() -> Any:
        return open_source(interface, channel, rig, bitrate, slcan_reader, use_filters, kwargs)

    try:
        source = _open()
    except BusGone as exc:
        raise RuntimeFailure(str(exc)) from None
    desc = {"kind": "live", "interface": interface, "channel": channel, "bitrate": bitrate,
            "reader": slcan_reader if interface == "slcan" else "python-can",
            "filters": [f"{f['can_id']:03X}:{f['can_mask']:03X}" for f in
                        (kernel_filters(rig) if use_filters and interface in FILTER_INTERFACES else [])]}
    header = CaptureHeader(
        schema_version=CAPTURE_VERSION, type="header", source=desc, rig=rig,
        base_id=rig.can.base_id if rig is not None else protocol.Mapping().base_id,
        absent_rule=rig.can.absent_rule if rig is not None else "y1023",
        start_time_s=time.time(), tool_version=__version__, argv=list(argv or []))
    try:
        writer = CaptureWriter(output, header, fsync=True)
    except PixartError:
        source.close()
        raise
    sink = Sink(writer, rig, Tally(name=f"{interface} {channel or ''}".strip(), unit="frame", strict=strict))
    loop = _Loop(sink, _open, source, stop, duration_s, max_frames, reconnect, flush_s, on_progress)
    reason, error = "end", None
    try:
        reason, error = loop.run()
    except PixartError as exc:
        reason, error = "invalid", exc
        raise
    except KeyboardInterrupt:
        reason = "signal"
        raise
    finally:
        loop.close()
        sink.flush()
        writer.write_trailer(sink.trailer(reason, reconnects=loop.reconnects,
                                          error=str(error) if error else None))
        writer.close()
    if reason == "bus_error":
        raise RuntimeFailure(f"{channel or interface}: bus lost after {sink.frames} frames: {error}; "
                             f"what was received is in {io.output_name(output)}")
    return sink.trailer(reason, reconnects=loop.reconnects)


def _drain_nowait(q: queue.SimpleQueue[Any]) -> list[Any]:
    out = []
    while True:
        try:
            out.append(q.get_nowait())
        except queue.Empty:
            return out


class _Reader(threading.Thread):
    """Reads the source in its own thread so that writing and fsyncing never delay the port."""

    def __init__(self, source: Any) -> None:
        super().__init__(name="pixart-capture-reader", daemon=True)
        self.source = source
        self.queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self.halt = threading.Event()

    def run(self) -> None:
        pace = float(getattr(self.source, "min_interval_s", 0.0))
        last = 0.0
        while not self.halt.is_set():
            if pace:
                wait = last + pace - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                last = time.monotonic()
            try:
                raw = self.source.read_raw(READ_TIMEOUT_S)
            except BusGone as exc:
                self.queue.put(exc)
                return
            except Exception as exc:  # an interface bug must not hang the capture
                self.queue.put(BusGone(f"{type(exc).__name__}: {exc}"))
                return
            if raw is not None:
                self.queue.put(raw)

    def stop(self) -> None:
        self.halt.set()
        self.join(timeout=5)


class _Loop:
    """The consumer loop of :func:`live`: takes what the reader thread got, decodes and writes it."""

    def __init__(self, sink: Sink, opener: Callable[[], Any], source: Any, stop: threading.Event,
                 duration_s: float | None, max_frames: int | None, reconnect: bool, flush_s: float,
                 on_progress: Callable[[ProgressInfo], None] | None) -> None:
        self.sink, self.opener, self.stop = sink, opener, stop
        self.duration_s, self.max_frames, self.reconnect = duration_s, max_frames, reconnect
        self.flush_s, self.on_progress = flush_s, on_progress
        self.reconnects = 0
        self.t0 = time.monotonic()
        self.source: Any = source
        self.reader: _Reader | None = _Reader(source)
        self.reader.start()

    def _left(self) -> float | None:
        return None if self.duration_s is None else self.duration_s - (time.monotonic() - self.t0)

    def run(self) -> tuple[str, BaseException | None]:
        last_flush = time.monotonic()
        while True:
            if self.stop.is_set():
                return "signal", None
            left = self._left()
            if left is not None and left <= 0:
                return "duration", None
            timeout = READ_TIMEOUT_S if left is None else max(0.0, min(READ_TIMEOUT_S, left))
            assert self.reader is not None
            items, failure = self._drain(timeout)
            if items and self._take(self.source.decode_many(items)):
                return "frames", None
            if failure is not None:
                self.sink.flush()
                if not self.reconnect:
                    return "bus_error", failure
                if not self._reopen(failure):
                    return ("signal" if self.stop.is_set() else "duration"), None
                continue
            now = time.monotonic()
            if now - last_flush >= self.flush_s or self.sink.pending >= 65_536:
                self.sink.flush()
                last_flush = now
                if self.on_progress is not None:
                    self.on_progress(ProgressInfo(self.sink.frames, now - self.t0, self.sink.health_counts()))

    def _drain(self, timeout: float) -> tuple[list[Any], BaseException | None]:
        """Wait up to ``timeout`` s for the reader, then take everything it queued (decoding many
        reads at once costs far less than one by one). Returns (raw items, a bus failure or None)."""
        assert self.reader is not None
        items: list[Any] = []
        try:
            first = self.reader.queue.get(timeout=timeout)
        except queue.Empty:
            return items, None
        time.sleep(BATCH_WAIT_S)  # let a few more reads arrive: one decode per ~20 ms
        for item in [first, *_drain_nowait(self.reader.queue)]:
            if isinstance(item, BaseException):
                return items, item
            items.append(item)
        return items, None

    def _take(self, item: tuple[Block, list[Event]]) -> bool:
        """Store one batch; True when --frames is reached."""
        block, events = item
        limit = None if self.max_frames is None else self.max_frames - self.sink.frames
        self.sink.add(block, events, limit=limit)
        return self.max_frames is not None and self.sink.frames >= self.max_frames

    def _reopen(self, exc: BaseException) -> bool:
        """Reopen the bus with backoff; False when stopped or out of time first."""
        log.warning("bus lost (%s); reconnecting", exc)
        self.close()
        for attempt in range(1_000_000):
            delay = BACKOFF_S[min(attempt, len(BACKOFF_S) - 1)]
            left = self._left()
            if left is not None and left <= 0:
                return False
            if self.stop.wait(delay if left is None else min(delay, left)):
                return False
            try:
                self.source = self.opener()
            except BusGone as again:
                log.info("reconnect attempt %d failed: %s", attempt + 1, again)
                continue
            self.reconnects += 1
            self.reader = _Reader(self.source)
            self.reader.start()
            log.warning("bus reopened after %d attempt(s)", attempt + 1)
            return True
        return False

    def close(self) -> None:
        """Stop the reader thread, store what it had already received, close the bus."""
        if self.reader is not None:
            self.reader.stop()
            items = [i for i in _drain_nowait(self.reader.queue) if not isinstance(i, BaseException)]
            if items and not (self.max_frames is not None and self.sink.frames >= self.max_frames):
                try:
                    self._take(self.source.decode_many(items))
                except PixartError as exc:  # --strict on the last batch: the run is ending anyway
                    log.error("%s", exc)
            self.reader = None
        if self.source is not None:
            self.source.close()
            self.source = None
