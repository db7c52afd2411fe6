"""A chunked reader for slcan (Lawicel ASCII) adaptors on a serial port.

python-can's ``slcan`` interface reads the port one byte at a time and falls behind above ~6-7 k
frames/s. This reader takes everything the port holds (``read(in_waiting)``), splits it on CR and
decodes the canonical ``t<id:3><dlc=8><16 hex>`` lines with numpy in one go; other lines (another
DLC, ``T`` extended, ``r``/``R`` remote, ``d``/``D``/``b``/``B`` FD, adaptor replies) are handled one
at a time. Every frame of one read gets the host time of that read.
"""

from __future__ import annotations

import contextlib
import logging
import time

import numpy as np

from pixart_cli.capture.candump import _HEX
from pixart_cli.capture.sink import Block, Event
from pixart_cli.errors import UsageError

log = logging.getLogger(__name__)

BITRATE_CODES = {10_000: "S0", 20_000: "S1", 50_000: "S2", 100_000: "S3", 125_000: "S4",
                 250_000: "S5", 500_000: "S6", 750_000: "S7", 1_000_000: "S8"}
"""slcan ``S`` commands per bit rate, bit/s."""

REPLY_PREFIXES = ("V", "v", "N", "F", "z", "Z")
"""Lines an adaptor sends in reply to commands (version, serial number, status, send acks)."""


class BusGone(Exception):
    """The bus or adaptor went away (read or write failed)."""


class ChunkedSlcan:
    """An slcan adaptor on serial port ``channel`` (``/dev/ttyACM0``, a pty, a pyserial URL)."""

    def __init__(self, channel: str, bitrate: int | None = None, tty_baudrate: int = 115_200,
                 listen_only: bool = False, read_timeout_s: float = 0.05) -> None:
        import serial

        if bitrate is not None and bitrate not in BITRATE_CODES:
            raise UsageError(f"--bitrate {bitrate} is not an slcan bit rate, choose one of "
                             f"{', '.join(map(str, BITRATE_CODES))}")
        try:
            self.port = serial.serial_for_url(channel, baudrate=tty_baudrate, timeout=read_timeout_s)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise BusGone(f"cannot open {channel}: {exc}") from None
        self.channel = channel
        self._timeout = read_timeout_s
        self._buf = b""
        self.count = 0
        try:
            self._command("C")
            if bitrate is not None:
                self._command(BITRATE_CODES[bitrate])
            self._command("L" if listen_only else "O")
        except BusGone:
            self.close()
            raise

    def _command(self, cmd: str) -> None:
        import serial

        try:
            self.port.write(cmd.encode("ascii") + b"\r")
            self.port.flush()
        except (serial.SerialException, OSError) as exc:
            raise BusGone(f"{self.channel}: write failed: {exc}") from None

    def read_raw(self, timeout: float) -> tuple[float, bytes] | None:
        """The bytes the port holds and their host receive time (waits up to ``timeout`` s for the
        first byte); None when nothing came. Cheap, so a reader thread can call it in a tight loop."""
        import serial

        try:
            if timeout != self._timeout:  # pyserial reconfigures the tty on every change
                self.port.timeout = self._timeout = max(timeout, 0.0)
            data = self.port.read(max(self.port.in_waiting, 1))
            if data:
                more = self.port.in_waiting
                if more:
                    data += self.port.read(more)
        except (serial.SerialException, OSError) as exc:
            raise BusGone(f"{self.channel}: {exc}") from None
        return (time.time(), data) if data else None

    def decode(self, raw: tuple[float, bytes] | None) -> tuple[Block, list[Event]]:
        """Decode what :meth:`read_raw` returned (complete lines; a partial one waits for more)."""
        if raw is None:
            return Block.empty(), []
        now, data = raw
        buf = self._buf + data
        cut = buf.rfind(b"\r")
        if cut < 0:
            self._buf = buf
            return Block.empty(), []
        self._buf = buf[cut + 1:]
        block, events, n = decode_lines(buf[:cut + 1], now, self.count + 1)
        self.count += n
        return block, events

    def decode_many(self, raws: list[tuple[float, bytes]]) -> tuple[Block, list[Event]]:
        """Decode several reads at once (one numpy pass); each line gets the time of the read that
        completed it."""
        if len(raws) == 1:
            return self.decode(raws[0])
        times = np.array([t for t, _ in raws], dtype=np.float64)
        data = b"".join(d for _, d in raws)
        ends = np.cumsum([len(d) for _, d in raws])
        buf = self._buf + data
        cut = buf.rfind(b"\r")
        if cut < 0:
            self._buf = buf
            return Block.empty(), []
        self._buf = buf[cut + 1:]
        complete = buf[:cut + 1]
        cr = np.flatnonzero(np.frombuffer(complete, dtype=np.uint8) == 13) - (len(buf) - len(data))
        t_line = times[np.minimum(np.searchsorted(ends, cr, side="right"), len(times) - 1)]
        block, events, n = decode_lines(complete, t_line, self.count + 1)
        self.count += n
        return block, events

    def read(self, timeout: float) -> tuple[Block, list[Event]]:
        """Everything that arrived, decoded."""
        return self.decode(self.read_raw(timeout))

    min_interval_s = 0.004
    """The reader thread reads at most this often, so each read takes a few dozen frames (the pty or
    USB buffer holds ~100 ms at 9,000 frames/s) instead of waking for every frame."""

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.port.write(b"C\r")
            self.port.flush()
        with contextlib.suppress(Exception):
            self.port.close()


def decode_lines(buf: bytes, t_s: float | np.ndarray, first: int) -> tuple[Block, list[Event], int]:
    """Decode CR-terminated slcan lines (``t_s``: one time for all, or one per line). Returns frames, events and how many frames/events were
    numbered (``first`` is the number of the first one; replies and blank lines are not numbered)."""
    a = np.frombuffer(buf, dtype=np.uint8)
    cr = np.flatnonzero(a == 13)
    starts = np.empty(len(cr), dtype=np.int64)
    if len(cr):
        starts[0] = 0
        starts[1:] = cr[:-1] + 1
    lengths = cr - starts
    last = max(len(a) - 1, 0)
    head = a[np.clip(starts, 0, last)]
    canon = (lengths == 21) & (head == ord("t")) & (a[np.clip(starts + 4, 0, last)] == ord("8"))
    nib = _HEX[a[np.clip(starts[:, None] + 1 + np.arange(20)[None, :], 0, last)]]
    canon &= (nib[:, :3] != 255).all(axis=1) & (nib[:, 4:] != 255).all(axis=1)
    ids = (nib[:, 0].astype(np.int64) << 8) | (nib[:, 1].astype(np.int64) << 4) | nib[:, 2]
    data = ((nib[:, 4::2] << 4) | nib[:, 5::2]).astype(np.uint8)
    n = len(cr)
    dlc = np.full(n, 8, dtype=np.int64)
    ok = canon.copy()
    events: list[Event] = []
    numbered = np.zeros(n, dtype=bool)
    numbered[canon] = True
    for i in np.flatnonzero(~canon).tolist():
        line = buf[starts[i]:cr[i]].lstrip(b"\x07")
        res = _slow_line(line)
        if res is None:
            continue
        numbered[i] = True
        if len(res) == 2:
            ids[i], d = res  # type: ignore[misc]
            dlc[i] = len(d)
            data[i] = 0
            data[i, :len(d)] = np.frombuffer(d, dtype=np.uint8)
            ok[i] = True
        else:
            events.append(Event(0, str(res[0]), str(res[1]), int(res[2])))  # type: ignore[misc]
    number = np.cumsum(numbered) - 1 + first
    for ev, i in zip(events, [i for i in np.flatnonzero(numbered & ~ok).tolist()], strict=True):
        ev.where = int(number[i])
    sel = np.flatnonzero(ok)
    times = np.full(len(sel), t_s) if np.ndim(t_s) == 0 else np.asarray(t_s, dtype=np.float64)[sel]
    block = Block(times, ids[sel], dlc[sel], data[sel], number[sel].astype(np.int64))
    return block, events, int(numbered.sum())


def _slow_line(line: bytes) -> tuple[int, bytes] | tuple[str, str, int] | None:
    """One non-canonical line: (id, data) for a standard frame, (kind, text, value) for an event,
    None for a reply or blank line."""
    text = line.decode("ascii", errors="replace")
    if not text or text[0] in REPLY_PREFIXES:
        return None
    kind = text[0]
    try:
        if kind == "t":
            can_id, n = int(text[1:4], 16), int(text[4], 16)
            hexdata = text[5:5 + 2 * n]
            if n > 8 or len(hexdata) != 2 * n or len(text) not in (5 + 2 * n, 9 + 2 * n):
                return ("malformed", f"truncated frame {text[:30]!r}", 0)
            return can_id, bytes.fromhex(hexdata)
        if kind == "T":
            return ("extended", f"extended id {text[1:9]}", int(text[1:9], 16))
        if kind in "rR":
            return ("remote", f"remote frame {text[:12]!r}", 0)
        if kind in "dDbB":
            return ("fd", f"CAN FD frame {text[:12]!r}", 0)
    except (ValueError, IndexError):
        return ("malformed", f"bad slcan line {text[:30]!r}", 0)
    return ("malformed", f"unknown slcan line {text[:30]!r}", 0)
