"""A fake slcan (Lawicel) CAN-USB adaptor on a pseudo-terminal, for tests and benchmarks.

The adaptor owns the master side of ``os.openpty()``; readers open :attr:`FakeSlcan.port` (the slave
side) like ``/dev/ttyACM0``. It answers the commands python-can and our reader send (``C``, ``O``,
``L``, ``S0``..``S8``, ``V``, ``v``, ``N``, ``F``, empty lines) and, once the channel is open, writes
``t<id><dlc><data>\\r`` frames at its own pace from a known sequence, like a device: it never blocks;
frames wait in the adaptor's FIFO (``fifo_frames``, default 2048, ~230 ms at 9,000 frames/s) while
the pty buffer (~20 kB, ~100 ms) is full, and when the FIFO is full too, new frames are dropped and
counted. (A USB CDC-ACM adaptor has a 64 kB kernel tty buffer, ~300 ms, that a pty lacks; the FIFO
makes up the difference.) ``max_stall_s`` records the adaptor thread's own longest pause, which on a
loaded machine can cause drops that a real device would not see.

Frame ``k`` of the sequence (:func:`sequence_frame`) carries ``k`` in its payload
(x_a = k & 0xFFFF, x_b = k >> 16, y_a = k % 1000, y_b = k // 1000 % 1000, never 1023), so a receiver
recovers it with :func:`sequence_index` and can check order and completeness.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import os
import threading
import time
import tty
from collections.abc import Sequence

log = logging.getLogger(__name__)

REPLIES = {"V": b"V1013\r", "v": b"vSTM32\r", "N": b"NA123\r", "F": b"F00\r"}


def sequence_frame(k: int, base_id: int = 0x64, n_cameras: int = 16) -> tuple[int, bytes]:
    """(can_id, 8 payload bytes) of frame ``k`` of the known sequence."""
    can_id = base_id + k % (2 * n_cameras)
    xa, xb, ya, yb = k & 0xFFFF, (k >> 16) & 0xFFFF, k % 1000, (k // 1000) % 1000
    return can_id, bytes([xa >> 8, xa & 0xFF, ya >> 8, ya & 0xFF, xb >> 8, xb & 0xFF, yb >> 8, yb & 0xFF])


def sequence_index(xa: int, xb: int) -> int:
    """Invert :func:`sequence_frame` from a received frame's x_a and x_b."""
    return int(xa) | int(xb) << 16


def slcan_line(can_id: int, data: bytes) -> bytes:
    """The slcan text of a standard data frame, CR included."""
    return b"t%03X%d%s\r" % (can_id, len(data), data.hex().upper().encode())


class FakeSlcan:
    """A pretend slcan adaptor. Use as a context manager; :attr:`port` is the device path.

    ``rate_hz``: frames per second once open; ``total``: frames to send (None: until stopped);
    ``lines``: raw slcan lines (each ending in CR) to send instead of the known sequence."""

    def __init__(self, rate_hz: float = 1000.0, total: int | None = None, *, base_id: int = 0x64,
                 n_cameras: int = 16, lines: Sequence[bytes] | None = None, tick_s: float = 0.002,
                 fifo_frames: int = 2048) -> None:
        self.rate_hz = float(rate_hz)
        self.total = len(lines) if lines is not None and total is None else total
        self.base_id, self.n_cameras, self.lines, self.tick_s = base_id, n_cameras, lines, tick_s
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.port = os.ttyname(self.slave)
        self.sent = 0
        self.dropped = 0
        self.commands: list[str] = []
        self.opened = threading.Event()
        self.done = threading.Event()
        self._open = False
        self._t_open = 0.0
        self._pending = b""
        self._fifo: collections.deque[bytes] = collections.deque()
        self._next = 0
        self.fifo_frames = fifo_frames
        self.max_stall_s = 0.0
        self._cmd_buf = b""
        self._stop = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="fake-slcan", daemon=True)
        self._thread.start()

    # -- device side -------------------------------------------------------------------------

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.is_set():
            self._read_commands()
            if self._open:
                now = time.monotonic()
                self.max_stall_s = max(self.max_stall_s, now - last)
                last = now
                self._emit()
            else:
                last = time.monotonic()
            time.sleep(self.tick_s)

    def _read_commands(self) -> None:
        try:
            data = os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return
        self._cmd_buf += data
        while b"\r" in self._cmd_buf:
            line, self._cmd_buf = self._cmd_buf.split(b"\r", 1)
            self._answer(line.decode("ascii", errors="replace"))

    def _answer(self, cmd: str) -> None:
        self.commands.append(cmd)
        reply = b"\r"
        if cmd[:1] in ("O", "L"):
            if not self._open:
                self._open = True
                self._t_open = time.monotonic()
                self.sent = self.dropped = self._next = 0
                self._fifo.clear()
                self.opened.set()
        elif cmd[:1] == "C":
            self._open = False
        elif cmd[:1] in REPLIES:
            reply = REPLIES[cmd[:1]]
        elif cmd[:1] in ("t", "T", "r", "R"):
            reply = b"z\r"
        elif cmd and cmd[0] not in ("S", "s", "Y", "Z", "M", "m", "X", "W"):
            reply = b"\a"
        self._write_now(reply)

    def _write_now(self, data: bytes) -> None:
        with contextlib.suppress(OSError):
            os.write(self.master, data)

    def _frame(self, k: int) -> bytes:
        if self.lines is not None:
            return self.lines[k]
        return slcan_line(*sequence_frame(k, self.base_id, self.n_cameras))

    def _emit(self) -> None:
        due = int((time.monotonic() - self._t_open) * self.rate_hz) - self._next
        if self.total is not None:
            due = min(due, self.total - self._next)
        for k in range(self._next, self._next + max(due, 0)):
            if len(self._fifo) < self.fifo_frames:
                self._fifo.append(self._frame(k))
            else:
                self.dropped += 1  # the adaptor's FIFO is full: the frame from the bus is lost
        self._next += max(due, 0)
        if self._pending:
            self._pending = self._pending[self._try_write(self._pending):]
            if self._pending:
                return
        while self._fifo:
            frames = [self._fifo[i] for i in range(min(len(self._fifo), 512))]
            blob = b"".join(frames)
            n = self._try_write(blob)
            done = 0
            for f in frames:
                if n <= 0:
                    break
                self._fifo.popleft()
                self.sent += 1
                if n < len(f):  # a frame half on the wire finishes later
                    self._pending = f[n:]
                    n = 0
                    break
                n -= len(f)
                done += 1
            if done < len(frames):
                break
        if self.total is not None and self._next >= self.total and not self._fifo and not self._pending:
            self.done.set()

    def _try_write(self, data: bytes) -> int:
        try:
            return os.write(self.master, data)
        except BlockingIOError:
            return 0
        except OSError:
            return 0

    # -- test side ---------------------------------------------------------------------------

    @property
    def offered(self) -> int:
        """Frames that came off the (pretend) bus so far: sent, dropped or waiting in the FIFO."""
        return self._next

    def wait_open(self, timeout: float = 10.0) -> bool:
        return self.opened.wait(timeout)

    def wait_done(self, timeout: float = 30.0) -> bool:
        """Wait until ``total`` frames were offered (sent or dropped)."""
        return self.done.wait(timeout)

    def unplug(self) -> None:
        """The adaptor vanishes: stop and close the pty (the reader's next read fails)."""
        self.close()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join(timeout=2)
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> FakeSlcan:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
