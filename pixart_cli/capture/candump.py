"""A fast, vectorised reader of candump ``-L`` logs (``(1525255426.863506) slcan0 068#0331027701B20273``).

The file is read in blocks of a few MB. Within a block numpy finds every line's ``(``, ``)`` and ``#``
and decodes, in bulk, the lines of the canonical shape: a 6-decimal timestamp, a 3-digit id, 16 hex
digits of data, with or without candump ``-x``'s `` R``/`` T`` suffix. Every other line (another id
width, another DLC, remote, FD, error frames, ``DROPCOUNT``, garbage) goes through
:func:`parse_line`, one at a time, and is merged back in line order. Timestamps are computed as
``int(micro-seconds) / 1e6``, which is the correctly rounded double of the decimal text, so they equal
``float(text)`` (what python-can's reader returns) exactly.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator
from typing import IO

import numpy as np
from numpy.typing import NDArray

from pixart_cli.capture.sink import Block, Event

log = logging.getLogger(__name__)

BLOCK_BYTES = 4 << 20
"""Bytes read per block (~60,000 lines); memory use does not depend on the log's length."""

CAN_ERR_FLAG = 0x20000000

_HEX = np.full(256, 255, dtype=np.uint8)
for _i, _c in enumerate(b"0123456789abcdef"):
    _HEX[_c] = _i
for _i, _c in enumerate(b"ABCDEF"):
    _HEX[_c] = 10 + _i
_DEC = np.full(256, 255, dtype=np.uint8)
for _i, _c in enumerate(b"0123456789"):
    _DEC[_c] = _i

_HEX_T = _HEX.tobytes()
_DEC_T = _DEC.tobytes()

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


def parse_block(buf: bytes, lineno0: int) -> tuple[Block, list[Event], int]:
    """Parse whole lines (``buf`` ends with a newline). Returns frames, events, lines consumed.

    ``lineno0`` is the 1-based number of the block's first line."""
    a = np.frombuffer(buf, dtype=np.uint8)
    nl = np.flatnonzero(a == 10)
    n = len(nl)
    if n == 0:
        return Block.empty(), [], 0
    starts = np.empty(n, dtype=np.int64)
    starts[0] = 0
    starts[1:] = nl[:-1] + 1
    rowlen = nl - starts + 1
    t = np.zeros(n, dtype=np.float64)
    ids = np.zeros(n, dtype=np.int64)
    data = np.zeros((n, 8), dtype=np.uint8)
    ok = np.zeros(n, dtype=bool)
    # every byte mapped to its hex / decimal digit value (255: not one) by bytes.translate, one C
    # pass over the block, so the columns below are plain slices rather than table lookups
    ah = np.frombuffer(buf.translate(_HEX_T), dtype=np.uint8)
    ad = np.frombuffer(buf.translate(_DEC_T), dtype=np.uint8)
    if (rowlen == rowlen[0]).all():
        size = n * int(rowlen[0])
        shape = (n, int(rowlen[0]))
        _fast_rows(a[:size].reshape(shape), ah[:size].reshape(shape), ad[:size].reshape(shape),
                   None, t, ids, data, ok)
    else:
        for length in np.unique(rowlen).tolist():
            same = np.flatnonzero(rowlen == length)
            if length >= 30 and len(same) >= 8:
                idx = starts[same][:, None] + np.arange(length)[None, :]
                _fast_rows(a[idx], ah[idx], ad[idx], same, t, ids, data, ok)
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


_HIGH_NIBBLES = np.uint64(0xF0F0F0F0F0F0F0F0)


def _gather_valid(gx: NDArray[np.uint8], cols: list[int]) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
    """Columns ``cols`` of the digit-value matrix ``gx`` -> (n, len(cols)) values and a per-row flag
    saying every one was a digit (< 16; the tables map anything else to 255). Checked 8 bytes at a
    time through a uint64 view."""
    pad = (-len(cols)) % 8
    vals = np.ascontiguousarray(np.take(gx, cols + [cols[0]] * pad, axis=1))
    words = vals.view(np.uint64)
    acc = words[:, 0].copy()
    for k in range(1, words.shape[1]):
        acc |= words[:, k]
    return vals, (acc & _HIGH_NIBBLES) == 0


def _fast_rows(g: NDArray[np.uint8], gh: NDArray[np.uint8], gd: NDArray[np.uint8],
               rows: NDArray[np.int64] | None, t: NDArray[np.float64], ids: NDArray[np.int64],
               data: NDArray[np.uint8], ok: NDArray[np.bool_]) -> None:
    """Decode the rows of ``g`` (equal-length lines, one per row, newline included; ``gh``/``gd``
    the same bytes as hex / decimal digit values) that share the first row's canonical layout;
    fill t, ids, data and ok at ``rows`` (None: all rows, in order)."""
    lay = _layout(g[0])
    if lay is None:
        lay = _layout(g[len(g) // 2])
    if lay is None:
        return
    cp, hc, dend, cr = lay
    good = ((g[:, 0] == ord("(")) & (g[:, cp] == ord(")")) & (g[:, cp - 7] == ord("."))
            & (g[:, cp + 1] == ord(" ")) & (g[:, hc - 4] == ord(" ")) & (g[:, hc] == ord("#")))
    if cr:
        good &= g[:, -2] == 13
    if dend != g.shape[1] - 1 - cr:
        good &= (g[:, dend] == ord(" ")) & np.isin(g[:, dend + 1], list(b"RTrt"))
    w = cp - 8
    dec, dec_ok = _gather_valid(gd, [*range(1, cp - 7), *range(cp - 6, cp)])
    hexv, hex_ok = _gather_valid(gh, [*range(hc - 3, hc), *range(hc + 1, hc + 17)])
    good &= dec_ok & hex_ok
    # micro-seconds since the epoch: every partial sum is an integer below 2**53, so exact in float64
    total = dec[:, :w + 6].astype(np.float64) @ (10.0 ** np.arange(w + 5, -1, -1))
    good &= total < float(1 << 53)
    if rows is None and good.all():
        t[:] = total / 1e6
        ids[:] = hexv[:, :3].astype(np.int64) @ np.array([256, 16, 1], dtype=np.int64)
        data[:] = (hexv[:, 3:19:2] << 4) | hexv[:, 4:19:2]
        ok[:] = True
        return
    if rows is None:
        rows = np.arange(len(g))
    sel = rows[good]
    total, hexv = total[good], hexv[good]
    t[sel] = total / 1e6
    ids[sel] = hexv[:, :3].astype(np.int64) @ np.array([256, 16, 1], dtype=np.int64)
    data[sel] = (hexv[:, 3:19:2] << 4) | hexv[:, 4:19:2]
    ok[sel] = True


def iter_blocks(fh: IO[bytes], block_bytes: int = BLOCK_BYTES) -> Iterator[tuple[Block, list[Event], int]]:
    """Yield (frames, events, lines) per block of a binary candump stream (read1: pipes stream)."""
    rest = b""
    lineno = 1
    reader = getattr(fh, "read1", fh.read)
    while True:
        chunk = reader(block_bytes)
        if not chunk:
            break
        buf = rest + chunk
        cut = buf.rfind(b"\n")
        if cut < 0:
            rest = buf
            if len(rest) > 16 * block_bytes:
                raise ValueError("no line break in a very long stretch of input")
            continue
        rest = buf[cut + 1:]
        block, events, nlines = parse_block(buf[:cut + 1], lineno)
        lineno += nlines
        yield block, events, nlines
    if rest:
        block, events, nlines = parse_block(rest + b"\n", lineno)
        yield block, events, nlines
