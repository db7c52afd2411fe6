"""A fast, vectorised reader of candump ``-L`` logs (``(1525255426.863506) slcan0 068#0331027701B20273``).

The file is read in blocks of a few MB into one reused buffer. A block of equal-length lines is
viewed as a byte matrix (no copy), others are grouped by line length; the rows of the canonical
shape (a 6-decimal timestamp, a 3-digit id, 16 hex digits of data, with or without candump ``-x``'s
`` R``/`` T`` suffix) are checked column-wise and decoded in bulk: timestamp digits 8 at a time in
uint64 words (SWAR), payload hex digits a pair at a time through a 65,536-entry table. Every other
line (another id width, another DLC, remote, FD, error frames, ``DROPCOUNT``, garbage) goes through
:func:`parse_line`, one at a time, and is merged back in line order. Timestamps are the exact
integer of micro-seconds divided by 1e6, which is the correctly rounded double of the decimal text,
so they equal ``float(text)`` (what python-can's reader returns) exactly.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Iterator
from typing import IO

import numpy as np
from numpy.typing import NDArray

from pixart_cli.capture.sink import Block, Event

log = logging.getLogger(__name__)

BLOCK_BYTES = 4 << 20
"""Bytes read per block (~87,000 lines of 48 bytes); memory use does not depend on the log's length."""

CAN_ERR_FLAG = 0x20000000

_HEX = np.full(256, 255, dtype=np.uint8)
for _i, _c in enumerate(b"0123456789abcdef"):
    _HEX[_c] = _i
for _i, _c in enumerate(b"ABCDEF"):
    _HEX[_c] = 10 + _i

_LINE = re.compile(r"\((\d+(?:\.\d*)?)\)\s+(\S+)\s+([0-9A-Fa-f]+)#(\S*)(?:\s+([RTrt]))?")
_DROP = re.compile(r"DROPCOUNT:.*?dropped\s+(\d+)")
MAX_INT_DIGITS = 12


def looks_like_candump(first_line: bytes) -> bool:
    """True when a line has the shape of a candump -L line (for sniffing unknown suffixes)."""
    try:
        text = first_line.decode("ascii").strip()
    except UnicodeDecodeError:
        return False
    return _LINE.fullmatch(text) is not None


def parse_line(text: str, lineno: int) -> tuple[float, int, bytes] | Event | None:
    """One line, the slow way: a standard data frame ``(t_s, id, data)``, an Event, or None (blank)."""
    s = text.strip()
    if not s:
        return None
    if "DROPCOUNT" in s:
        m = _DROP.search(s)
        return Event(lineno, "dropcount", f"candump reports dropped frames: {s[:80]!r}",
                     int(m.group(1)) if m else 0)
    m = _LINE.fullmatch(s)
    if m is None:
        return Event(lineno, "malformed", f"not a candump -L line: {s[:60]!r}")
    t_s, _, id_text, rest = float(m.group(1)), m.group(2), m.group(3), m.group(4)
    if not math.isfinite(t_s):
        return Event(lineno, "malformed", f"timestamp of {len(m.group(1))} characters is not a finite time")
    if len(id_text) not in (3, 8):
        return Event(lineno, "malformed", f"CAN id {id_text!r} is neither 3 nor 8 hex digits")
    can_id = int(id_text, 16)
    if len(id_text) == 8 and can_id & CAN_ERR_FLAG:
        return Event(lineno, "error", f"error frame {id_text}#{rest}")
    if rest.startswith("#"):
        return Event(lineno, "fd", f"CAN FD frame {id_text}#{rest[:20]}")
    if rest[:1] in ("R", "r"):
        return Event(lineno, "remote", f"remote frame {id_text}#{rest}")
    if len(rest) % 2 or len(rest) > 16 or (rest and _HEX[np.frombuffer(rest.encode(), np.uint8)].max() == 255):
        return Event(lineno, "malformed", f"truncated or bad payload {id_text}#{rest[:20]!r}")
    if len(id_text) == 8:
        return Event(lineno, "extended", f"extended id {id_text}", can_id & 0x1FFFFFFF)
    if can_id > 0x7FF:
        return Event(lineno, "malformed", f"standard id {id_text} above 7FF")
    return t_s, can_id, bytes.fromhex(rest)


def parse_block(buf: bytes | bytearray, lineno0: int, end: int | None = None
                ) -> tuple[Block, list[Event], int]:
    """Parse the whole lines in ``buf[:end]`` (which ends with a newline; ``end`` None: all of it).
    Returns frames, events, lines consumed. ``lineno0`` is the 1-based number of the first line.

    The frames are new arrays: nothing returned refers to ``buf``."""
    size = len(buf) if end is None else end
    length = buf.find(b"\n", 0, size) + 1
    if length == 0:
        return Block.empty(), [], 0
    a = np.frombuffer(buf, dtype=np.uint8, count=size)
    regular = size % length == 0 and bool((a[length - 1::length] == 10).all())
    if regular:
        # every line may have the first one's length: decode the block as an (n, length) byte
        # matrix (no copy). It does when every row decodes (a decoded row holds no newline) or,
        # failing that, when there are no other newlines
        n = size // length
        t, ids, data, ok = _columns(n)
        _fast_rows(a.reshape(n, length), None, t, ids, data, ok)
        if ok.all():
            dlc = np.full(n, 8, dtype=np.int64)
            return Block(t, ids, dlc, data, np.arange(lineno0, lineno0 + n, dtype=np.int64)), [], n
        regular = buf.count(b"\n", 0, size) == n
        starts = np.arange(n, dtype=np.int64) * length
        nl = starts + (length - 1)
    if not regular:
        nl = np.flatnonzero(a == 10)
        n = len(nl)
        t, ids, data, ok = _columns(n)
        starts = np.empty(n, dtype=np.int64)
        starts[0] = 0
        starts[1:] = nl[:-1] + 1
        rowlen = nl - starts + 1
        for size in np.unique(rowlen).tolist():
            same = np.flatnonzero(rowlen == size)
            if size >= 30 and len(same) >= 8:
                idx = starts[same][:, None] + np.arange(size)[None, :]
                _fast_rows(a[idx], same, t, ids, data, ok)
    ends = nl - ((nl > starts) & (a[np.maximum(nl - 1, 0)] == 13))
    blank = ends <= starts
    slow = np.flatnonzero(~ok & ~blank)
    events: list[Event] = []
    dlc = np.full(n, 8, dtype=np.int64)
    for i in slow.tolist():
        text = buf[starts[i]:ends[i]].decode("utf-8", errors="replace")
        res = parse_line(text, lineno0 + i)
        if res is None:
            continue
        if isinstance(res, Event):
            events.append(res)
            continue
        t[i], ids[i] = res[0], res[1]
        d = res[2]
        dlc[i] = len(d)
        data[i, :len(d)] = np.frombuffer(d, dtype=np.uint8)
        ok[i] = True
    if ok.all():
        return Block(t, ids, dlc, data, np.arange(lineno0, lineno0 + n, dtype=np.int64)), events, n
    sel = np.flatnonzero(ok)
    return Block(t[sel], ids[sel], dlc[sel], data[sel], sel + lineno0), events, n


def _columns(n: int) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.uint8], NDArray[np.bool_]]:
    """Empty per-line outputs: times, ids, payloads (zeroed: bytes past the DLC are 0), decoded."""
    return (np.empty(n, dtype=np.float64), np.empty(n, dtype=np.int64), np.zeros((n, 8), dtype=np.uint8),
            np.zeros(n, dtype=bool))


def _layout(row: NDArray[np.uint8]) -> tuple[int, int, int, int] | None:
    """Columns (close paren, hash, data end, CR 0/1) of a canonical line, or None."""
    r = row.tobytes()
    cp, hc = r.find(b")"), r.find(b"#")
    if cp < 9 or hc < cp + 7:
        return None
    end = len(r) - 1 - (1 if r.endswith(b"\r\n") else 0)
    dend = end - 2 if r[end - 2:end] in (b" R", b" T", b" r", b" t") else end
    if dend - hc - 1 != 16 or cp - 8 > MAX_INT_DIGITS:
        return None
    return cp, hc, dend, len(r) - 1 - end


_NAME_OK = np.ones(256, dtype=bool)
"""Bytes the fast path takes in an interface name: any ASCII byte but whitespace (what Python's
``split`` and ``\\s`` see, ``\\x1c``-``\\x1f`` included: python-can splits a line there). Other
bytes send the line to :func:`parse_line`."""
_NAME_OK[[9, 10, 11, 12, 13, 28, 29, 30, 31, 32]] = False
_NAME_OK[128:] = False

_U = np.uint64
_ZEROS8 = _U(0x3030303030303030)
_HIGH = _U(0x8080808080808080)
_ADD46 = _U(0x4646464646464646)
_M1 = _U(0x000000FF000000FF)
_MUL1 = _U(100 + (1000000 << 32))
_MUL2 = _U(1 + (10000 << 32))
_HEX_BAD = _U(0xFF00FF00FF00FF00)
_TWO53 = _U(1 << 53)

# a pair of ASCII characters read as a little-endian uint16 (first character in the low byte) ->
# the byte value they spell in hex, 0xFFFF when either is not a hex digit
_HEXPAIR = np.where((_HEX[None, :] < 16) & (_HEX[:, None] < 16),  # [second char, first char]
                    (_HEX[None, :].astype(np.uint16) << 4) | _HEX[:, None], 0xFFFF).astype(np.uint16).reshape(-1)


def _decimal(digits: NDArray[np.uint8]) -> tuple[NDArray[np.uint64], NDArray[np.bool_]]:
    """(m, 8K) ASCII bytes, K <= 3 -> (m,) the decimal integer they spell (uint64, exact up to 19
    digits) and a per-row flag that every byte was a digit.

    Eight digits at a time in one uint64 (SWAR): the word's bytes are in text order, first digit
    lowest. A byte outside '0'..'9' sets its high bit in ``v - 0x30..``, ``v + 0x46..`` or ``v``
    itself (ASCII bytes below 0x80 never carry into the next byte). Then '0' is subtracted, adjacent
    digits fold into 2-digit numbers (``v * 10 + (v >> 8)``), and two multiplications combine the
    four 2-digit numbers into the 8-digit value."""
    w = digits.view("<u8")
    bad = np.zeros(w.shape[0], dtype=np.uint64)
    acc = np.zeros(w.shape[0], dtype=np.uint64)
    for k in range(w.shape[1]):
        v = w[:, k]
        bad |= v | (v + _ADD46) | (v - _ZEROS8)
        v = v - _ZEROS8
        v = v * _U(10) + (v >> _U(8))
        v = ((v & _M1) * _MUL1 + ((v >> _U(16)) & _M1) * _MUL2) >> _U(32)
        acc = acc * _U(100_000_000) + v
    return acc, (bad & _HIGH) == 0


def _fast_rows(g: NDArray[np.uint8], rows: NDArray[np.int64] | None, t: NDArray[np.float64],
               ids: NDArray[np.int64], data: NDArray[np.uint8], ok: NDArray[np.bool_]) -> None:
    """Decode the rows of ``g`` (equal-length lines, one per row, newline included) that share the
    first row's canonical layout; fill t, ids, data and ok at ``rows`` (None: all rows, in order).

    Every row is checked column-wise: ``(`` ``.`` ``)`` and the spaces around the interface name
    and ``#`` in place, digits and hex digits where they belong, the suffix and CR if the first row
    has them. Timestamps: the digits as one integer of micro-seconds (exact below 2**53, checked)
    divided by 1e6, the correctly rounded double of the text (= ``float(text)``)."""
    lay = _layout(g[0])
    if lay is None:
        lay = _layout(g[len(g) // 2])
    if lay is None:
        return
    cp, hc, dend, cr = lay
    m = g.shape[0]
    good = ((g[:, 0] == ord("(")) & (g[:, cp] == ord(")")) & (g[:, cp - 7] == ord("."))
            & (g[:, cp + 1] == ord(" ")) & (g[:, hc - 4] == ord(" ")) & (g[:, hc] == ord("#")))
    for col in range(cp + 2, hc - 4):  # the interface name: no whitespace (python-can splits there)
        good &= _NAME_OK[g[:, col]]
    if cr:
        good &= g[:, -2] == 13
    if dend != g.shape[1] - 1 - cr:
        low = g[:, dend + 1] | 0x20  # R T r t
        good &= (g[:, dend] == ord(" ")) & ((low == ord("r")) | (low == ord("t")))
    # timestamp: the integer and fraction digits right-aligned in 8K bytes after leading '0's
    w = cp - 8
    width = 8 * ((w + 6 + 7) // 8)
    pad = width - (w + 6)
    dig = np.empty((m, width), dtype=np.uint8)
    dig[:, :pad] = ord("0")
    dig[:, pad:pad + w] = g[:, 1:cp - 7]
    dig[:, pad + w:] = g[:, cp - 6:cp]
    micros, dec_ok = _decimal(dig)
    good &= dec_ok & (micros < _TWO53)
    # payload: 8 hex pairs through the pair table; the id: 3 hex digits
    pairs = np.take(_HEXPAIR, g[:, hc + 1:hc + 17].view("<u2"))
    pw = pairs.view(np.uint64)
    good &= ((pw[:, 0] | pw[:, 1]) & _HEX_BAD) == 0
    h = np.take(_HEX, g[:, hc - 3:hc])
    good &= ((h[:, 1] | h[:, 2]) < 16) & (h[:, 0] < 8)  # a standard id is at most 7FF
    can_id = (h[:, 0].astype(np.int64) << 8) | (h[:, 1].astype(np.int64) << 4) | h[:, 2]
    if rows is None and good.all():
        t[:] = micros.astype(np.float64) / 1e6
        ids[:] = can_id
        data[:] = pairs
        ok[:] = True
        return
    if rows is None:
        rows = np.arange(m)
    sel = rows[good]
    t[sel] = micros[good].astype(np.float64) / 1e6
    ids[sel] = can_id[good]
    data[sel] = pairs[good]
    ok[sel] = True


def iter_blocks(fh: IO[bytes], block_bytes: int = BLOCK_BYTES) -> Iterator[tuple[Block, list[Event], int]]:
    """Yield (frames, events, lines) per block of a binary candump stream.

    Reads with ``readinto1`` (pipes stream: whatever is available, at most a block) into one
    buffer reused for every block, so the log's bytes are copied once and no fresh memory is
    touched per block; the incomplete last line of a block moves to the buffer's front. A NUL
    byte in the first ``block_bytes`` of the input (a sparse or binary file, ``/dev/zero`` piped
    in) is refused there (ValueError), before the buffer grows looking for a line break."""
    buf = bytearray(block_bytes)
    keep = 0  # bytes of an incomplete line at the buffer's front
    lineno = 1
    seen = 0  # bytes read so far (the first block's are checked for NUL)
    reader = getattr(fh, "readinto1", None) or fh.readinto  # type: ignore[attr-defined]
    while True:
        if keep == len(buf):  # a line longer than the buffer
            if len(buf) >= 16 * block_bytes:
                raise ValueError("no line break in a very long stretch of input")
            buf = buf + bytearray(len(buf))
        with memoryview(buf) as view, view[keep:] as free:
            got = reader(free)
        if not got:
            break
        end = keep + got
        if seen < block_bytes:
            at = buf.find(b"\0", keep, min(end, keep + block_bytes - seen))
            if at >= 0:
                raise ValueError(f"byte 0x00 at offset {seen + at - keep} (binary data, not a text log)")
        seen += got
        cut = buf.rfind(b"\n", 0, end)
        if cut < 0:
            keep = end
            continue
        block, events, nlines = parse_block(buf, lineno, cut + 1)
        lineno += nlines
        keep = end - cut - 1
        buf[:keep] = buf[cut + 1:end]
        yield block, events, nlines
    if keep:
        block, events, nlines = parse_block(bytes(buf[:keep]) + b"\n", lineno)
        yield block, events, nlines
