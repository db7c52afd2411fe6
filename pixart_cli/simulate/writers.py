"""Capture writers: a vectorised candump ``-L`` writer (optionally gzip) and python-can's ASC / BLF.

All writers stream into a temporary file beside the target and ``os.replace`` it at the end, so an
interrupted run never leaves a half capture under the final name (the atomic-write rule of
pixart_cli.io, for a file too large to hold in memory).
"""

from __future__ import annotations

import contextlib
import gzip
import logging
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from pixart_cli.errors import RuntimeFailure
from pixart_cli.simulate.engine import Frames

log = logging.getLogger(__name__)

HEX = np.frombuffer(b"0123456789ABCDEF", dtype=np.uint8)
DIGITS = np.frombuffer(b"0123456789", dtype=np.uint8)


def format_candump(frames: Frames, channel: str = "slcan0") -> bytes:
    """candump ``-L`` lines ``(1765000000.123456) slcan0 068#0331027701B20273\\n`` for standard-id,
    DLC 8 frames, built column by column in one (N, line) byte array. Times must be 10-digit Unix
    seconds (2001..2286); other times fall back to Python formatting."""
    n = len(frames)
    if n == 0:
        return b""
    sec, usec = np.divmod(frames.t_us, 1_000_000)
    if sec.min() < 1_000_000_000 or sec.max() > 9_999_999_999:
        return _format_slow(frames, channel)
    ch = channel.encode("ascii")
    width = 1 + 10 + 1 + 6 + 2 + len(ch) + 1 + 3 + 1 + 16 + 1
    buf = np.empty((n, width), dtype=np.uint8)
    buf[:, 0] = ord("(")
    for i in range(10):
        buf[:, 1 + i] = DIGITS[(sec // 10 ** (9 - i)) % 10]
    buf[:, 11] = ord(".")
    for i in range(6):
        buf[:, 12 + i] = DIGITS[(usec // 10 ** (5 - i)) % 10]
    buf[:, 18] = ord(")")
    buf[:, 19] = ord(" ")
    pos = 20
    buf[:, pos:pos + len(ch)] = np.frombuffer(ch, dtype=np.uint8)
    pos += len(ch)
    buf[:, pos] = ord(" ")
    pos += 1
    cid = frames.can_id
    for i, shift in enumerate((8, 4, 0)):
        buf[:, pos + i] = HEX[(cid >> shift) & 0xF]
    pos += 3
    buf[:, pos] = ord("#")
    pos += 1
    buf[:, pos:pos + 16:2] = HEX[frames.data >> 4]
    buf[:, pos + 1:pos + 16:2] = HEX[frames.data & 0xF]
    buf[:, -1] = ord("\n")
    return buf.tobytes()


def _format_slow(frames: Frames, channel: str) -> bytes:
    lines = [f"({t // 1_000_000}.{t % 1_000_000:06d}) {channel} {i:03X}#{bytes(d).hex().upper()}\n"
             for t, i, d in zip(frames.t_us.tolist(), frames.can_id.tolist(), frames.data, strict=True)]
    return "".join(lines).encode("ascii")


class CaptureWriter:
    """Stream frames into ``path`` in one of the formats ``log`` (candump, gzip when ``gzipped``),
    ``asc`` or ``blf``. Use as a context manager; the file appears only on a clean exit."""

    def __init__(self, path: Path, fmt: str, *, gzipped: bool = False, channel: str = "slcan0") -> None:
        self.path, self.fmt, self.gzipped, self.channel = Path(path), fmt, gzipped, channel
        self._fh: Any = None
        self._raw: Any = None
        self._can_writer: Any = None
        self._tmp = ""
        self._can_channel = 1

    def __enter__(self) -> CaptureWriter:
        directory = self.path.parent
        try:
            directory.mkdir(parents=True, exist_ok=True)
            fd, self._tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=directory)
        except OSError as exc:
            raise RuntimeFailure(f"{self.path}: cannot write: {exc.strerror or exc}") from None
        os.close(fd)
        if self.fmt == "log":
            self._raw = open(self._tmp, "wb", buffering=1 << 20)
            # no file name and mtime 0 in the gzip header, so equal runs give equal bytes
            self._fh = (gzip.GzipFile(filename="", mode="wb", compresslevel=6, fileobj=self._raw,
                                      mtime=0) if self.gzipped else self._raw)
        else:
            import can

            cls = {"asc": can.ASCWriter, "blf": can.BLFWriter}[self.fmt]
            # python-can's ASC writer prints channel + 1 (ASC numbers channels from 1), BLF as given
            self._can_channel = 0 if self.fmt == "asc" else 1
            self._can_writer = cls(self._tmp)
        return self

    def write(self, frames: Frames) -> None:
        """Append a time-ordered batch."""
        if self._fh is not None:
            self._fh.write(format_candump(frames, self.channel))
            return
        import can

        for t, cid, data in zip(frames.t_us.tolist(), frames.can_id.tolist(), frames.data, strict=True):
            self._can_writer.on_message_received(can.Message(
                timestamp=t / 1e6, arbitration_id=cid, is_extended_id=False, dlc=8,
                data=bytes(data), channel=self._can_channel, is_rx=True))

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        try:
            if self._fh is not None and self._fh is not self._raw:
                self._fh.close()  # the gzip stream; it leaves the raw file open
            if self._raw is not None:
                self._raw.flush()
                os.fsync(self._raw.fileno())
                self._raw.close()
            if self._can_writer is not None:
                self._can_writer.stop()
        finally:
            if exc_type is None:
                os.chmod(self._tmp, 0o644)  # mkstemp makes 0600; a capture is an ordinary file
                os.replace(self._tmp, self.path)
            else:
                with contextlib.suppress(OSError):
                    os.unlink(self._tmp)

