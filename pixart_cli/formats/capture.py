"""Writing and reading the capture file (JSON Lines; layout in :mod:`pixart_cli.models.capture`).

The writer appends one chunk line per block of frames and flushes (and fsyncs) each, so a killed
capture loses at most the block in memory. The reader accepts a file without a trailer and a torn
last line, and reports both in :class:`CaptureStatus`.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import orjson
from pydantic import BaseModel

from pixart_cli import io
from pixart_cli.errors import InvalidInput, RuntimeFailure
from pixart_cli.formats import output
from pixart_cli.formats.chunk import CHUNK_COLUMNS, check_chunk
from pixart_cli.models.capture import CaptureHeader, CaptureTrailer


@dataclass
class ChunkArrays:
    """One chunk as numpy columns (N frames). ``data`` is (N, 8) uint8 (bytes past ``dlc`` ignored);
    ``points`` is (N, 4) int64 x_a, y_a, x_b, y_b; the masks say where a value is null."""

    t_s: Any            # (N,) float64, Unix s
    can_id: Any         # (N,) int64
    dlc: Any            # (N,) int64, 0..8
    data: Any           # (N, 8) uint8
    camera_id: Any      # (N,) int64
    slot: Any           # (N,) int64, 0 or 2
    points: Any         # (N, 4) int64
    not_camera: Any     # (N,) bool: camera_id and slot null
    absent_a: Any       # (N,) bool: xa, ya null
    absent_b: Any       # (N,) bool: xb, yb null


_INT_TABLES: dict[int, Any] = {}
TABLE_MAX = 65_535


def _int_table(width: int) -> Any:
    """(TABLE_MAX + 2, width + 1) uint8: row v is v right-aligned in ``width`` characters and a
    comma; the last row is ``null``."""
    import numpy as np

    table = _INT_TABLES.get(width)
    if table is None:
        v = np.arange(TABLE_MAX + 1, dtype=np.int64)
        table = np.full((TABLE_MAX + 2, width + 1), ord(" "), dtype=np.uint8)
        table[:, width] = ord(",")
        rem = v.copy()
        for k in range(width):
            digit = (rem % 10).astype(np.uint8) + ord("0")
            rem //= 10
            show = (v >= 10 ** k) if k else np.ones(len(v), dtype=bool)
            table[:-1, width - 1 - k] = np.where(show, digit, ord(" "))
        table[-1, width - 4:width] = np.frombuffer(b"null", dtype=np.uint8)
        _INT_TABLES[width] = table
    return table


def _null_bits(null: Any) -> Any:
    """(N,) int64: 1 << 16 where ``null``, else 0 (for :func:`_int_column`)."""
    import numpy as np

    return np.asarray(null, dtype=bool).view(np.uint8).astype(np.int64) << 16


def _int_column(values: Any, null: Any, bounds: tuple[int, int] | None = None,
                null_bits: Any = None) -> Any:
    """JSON array of ints with nulls (bytes-like). Values 0..65535 are formatted by a table lookup in
    fixed width (space padding between tokens is valid JSON); other values go through orjson.

    ``bounds`` (lowest, highest of all ``values``) and ``null_bits`` (:func:`_null_bits` of
    ``null``) may be passed when the caller has them for several columns."""
    import numpy as np

    v = np.asarray(values, dtype=np.int64)
    if not null.any():
        return orjson.dumps(np.ascontiguousarray(v), option=orjson.OPT_SERIALIZE_NUMPY)
    if bounds is not None:
        lo, hi = bounds
    else:
        lo, hi = (int(v.min()), int(v.max())) if len(v) else (0, 0)
    if lo < 0 or hi > TABLE_MAX:  # only the non-null entries matter
        v = np.where(null, 0, v)
        lo, hi = int(v.min()), int(v.max())
        if lo < 0 or hi > TABLE_MAX:
            return orjson.dumps([None if m else int(x) for x, m in zip(v.tolist(), null.tolist(), strict=True)])
    width = 4 if hi < 10_000 else 5
    # row index: the value, or the null row (TABLE_MAX + 1 = 1 << 16) where masked; branch-free
    idx = v | (null_bits if null_bits is not None else _null_bits(null))
    np.minimum(idx, TABLE_MAX + 1, out=idx)
    table = _int_table(width)
    rows = table.view(f"V{width + 1}").reshape(-1)  # one fixed-size item per table row
    out = np.empty((len(v) + 1) * (width + 1), dtype=np.uint8)
    np.take(rows, idx, out=out[width + 1:].view(f"V{width + 1}"))
    out[-1] = ord("]")
    start = width  # the "[" goes right before the first entry
    out[start] = ord("[")
    return out.data[start:]


_HEX_UPPER = b"0123456789ABCDEF"
_HEX4: list[Any] = []


def _hex4_table() -> Any:
    """(65536,) uint32: two payload bytes read as a little-endian uint16 -> their four upper-case
    hex digits, as a uint32 whose memory order is the text order."""
    import numpy as np

    if not _HEX4:
        digits = np.frombuffer(_HEX_UPPER, dtype=np.uint8).astype(np.uint32)
        v = np.arange(65536)
        b0, b1 = v & 255, v >> 8
        _HEX4.append(digits[b0 >> 4] | (digits[b0 & 15] << 8) | (digits[b1 >> 4] << 16)
                     | (digits[b1 & 15] << 24))
    return _HEX4[0]


_SEP = b'", "'


def _hex_column(data: Any, dlc: Any) -> Any:
    """JSON array of payload hex strings (2 digits per byte, upper case), fixed width.

    Each frame is 20 bytes, ``", "`` (the previous string's end and the separator) then 16 hex
    digits written as four uint32 from a 65,536-entry table (two payload bytes per lookup); a short
    payload (DLC < 8) moves its digits right and pads before the opening quote. The first frame's
    ``",`` becomes ``[ `` and ``"]`` closes the array."""
    import numpy as np

    d = np.ascontiguousarray(data, dtype=np.uint8).reshape(-1, 8)
    n = d.shape[0]
    dl = np.asarray(dlc, dtype=np.int64)
    flat = np.empty(n * 20 + 2, dtype=np.uint8)
    words = flat[:n * 20].view(np.uint32).reshape(n, 5)
    words[:, 0] = np.frombuffer(_SEP, dtype=np.uint32)[0]
    words[:, 1:] = np.take(_hex4_table(), d.view("<u2"))
    rows = flat[:n * 20].reshape(n, 20)
    short = np.flatnonzero(dl != 8)
    if len(short):
        # row: '",' then spaces, '"' and 2 * dlc digits, right-aligned in the 20 bytes
        j = np.arange(18)[None, :]
        k = 2 * dl[short][:, None]
        body = rows[short, 4:]  # the 16 digits of each short row
        src = np.clip(j - (18 - k), 0, 15)
        shifted = np.take_along_axis(body, src, axis=1)
        quote = j == 17 - k
        rows[short, 2:] = np.where(j > 17 - k, shifted, np.where(quote, ord('"'), ord(" ")))
    flat[:2] = np.frombuffer(b"[ ", dtype=np.uint8)
    flat[-2:] = np.frombuffer(b'"]', dtype=np.uint8)
    return flat.data


def encode_chunk_parts(seq: int, a: ChunkArrays) -> list[Any]:
    """The JSON line (with its newline) of one chunk from numpy columns, as a list of bytes-like
    parts (written with writelines, no join copy)."""
    import numpy as np

    opt = orjson.OPT_SERIALIZE_NUMPY
    t = np.ascontiguousarray(a.t_s, dtype=np.float64)
    if not np.isfinite(t).all():
        raise ValueError("chunk t_s holds a non-finite time")
    p = np.asarray(a.points, dtype=np.int64).reshape(-1, 4)
    n = len(t)
    bounds = (int(p.min()), int(p.max())) if n else (0, 0)
    bits_a = _null_bits(a.absent_a) if a.absent_a.any() else None
    bits_b = _null_bits(a.absent_b) if a.absent_b.any() else None
    dlc = np.ascontiguousarray(a.dlc, dtype=np.int64)
    all8 = n > 0 and bool((dlc == 8).all())
    parts = [
        b'{"type":"chunk","seq":', str(int(seq)).encode(),
        b',"t_s":', orjson.dumps(t, option=opt),
        b',"can_id":', orjson.dumps(np.ascontiguousarray(a.can_id, dtype=np.int64), option=opt),
        b',"dlc":', b"[" + b"8," * (n - 1) + b"8]" if all8 else orjson.dumps(dlc, option=opt),
        b',"data":', _hex_column(a.data, dlc),
        b',"camera_id":', _int_column(a.camera_id, a.not_camera),
        b',"slot":', _int_column(a.slot, a.not_camera),
        b',"xa":', _int_column(p[:, 0], a.absent_a, bounds, bits_a),
        b',"ya":', _int_column(p[:, 1], a.absent_a, bounds, bits_a),
        b',"xb":', _int_column(p[:, 2], a.absent_b, bounds, bits_b),
        b',"yb":', _int_column(p[:, 3], a.absent_b, bounds, bits_b),
        b"}\n",
    ]
    return parts


@dataclass
class CaptureStatus:
    """What reading a capture found besides the frames."""

    header: CaptureHeader | None = None
    trailer: CaptureTrailer | None = None
    chunks: int = 0
    frames: int = 0
    torn_last_line: bool = False
    problems: list[str] = field(default_factory=list)
    size_bytes: int | None = None    # the file's size as stored (None: a pipe, stdin)
    bytes_read: int = 0              # of it read so far (progress: pixart_cli.progress.capture_chunks)

    @property
    def complete(self) -> bool:
        return self.trailer is not None and not self.torn_last_line

    def describe(self) -> str:
        """One human line: complete, or what is missing."""
        if self.complete:
            return f"{self.frames} frames in {self.chunks} chunks, complete"
        parts = []
        if self.trailer is None:
            parts.append("no trailer (capture was interrupted)")
        if self.torn_last_line:
            parts.append("torn last line ignored")
        return f"{self.frames} frames in {self.chunks} chunks, " + ", ".join(parts)


class CaptureWriter:
    """Appends a capture file line by line. Use as a context manager or call close()."""

    def __init__(self, path: str | os.PathLike[str], header: CaptureHeader, fsync: bool = True,
                 background_sync: bool = False, atomic: bool = False, header_room: int = 0) -> None:
        """``fsync``: fsync every line (live captures); otherwise once, in close(). With
        ``background_sync`` (and not ``fsync``) a thread fsyncs after each chunk while the caller
        goes on, so that the disk writes overlap the work and close() waits for little.
        ``atomic`` (replays): the lines go to a temporary file beside the output, which
        ``close(commit=True)`` renames over it and ``close(commit=False)`` removes, so a failed
        capture never replaces the previous file (outputs: :mod:`pixart_cli.formats.output`).
        ``header_room``: spaces kept at the end of the header line (valid JSON whitespace), so
        that :meth:`rewrite_header` can fill in what is known only at the end (a piped log's
        SHA-256)."""
        self.path = str(path)
        self._header_len = 0
        self._tmp: str | None = None
        self._final = Path(self.path)
        self._fsync = fsync
        self._seq = 0
        self.frames = 0
        self._bg: Any = None
        self._bg_wanted: Any = None
        self._bg_stop = False
        try:
            if self.path == io.STDIO:
                import sys

                self._fh: IO[bytes] = sys.stdout.buffer
            elif atomic and output.target_of(self.path)[0] == "file":
                self._final = output.target_of(self.path)[1]
                self._final.parent.mkdir(parents=True, exist_ok=True)
                fd, self._tmp = tempfile.mkstemp(prefix=f".{self._final.name}.", suffix=".tmp",
                                                 dir=self._final.parent)
                try:
                    os.chmod(self._tmp, output.target_mode(self._final))
                    self._fh = os.fdopen(fd, "wb")
                except BaseException:   # (EPERM on vfat): neither the handle nor the temp file stays
                    os.close(fd)
                    with contextlib.suppress(OSError):
                        os.unlink(self._tmp)
                    self._tmp = None
                    raise
            else:
                Path(self.path).parent.mkdir(parents=True, exist_ok=True)
                self._fh = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise RuntimeFailure(f"{self.path}: cannot write: {exc.strerror or exc}") from None
        try:
            line = orjson.dumps(header.model_dump(mode="json"), option=orjson.OPT_SERIALIZE_NUMPY)
            self._header_len = len(line) + max(0, header_room)
            self._raw_line([line.ljust(self._header_len), b"\n"])
        except BaseException:
            self.close(commit=False)
            raise
        if background_sync and not fsync and self.path != io.STDIO:
            import threading

            self._bg_wanted = threading.Event()
            self._bg = threading.Thread(target=self._sync_loop, args=(self._fh.fileno(),),
                                        name="pixart-capture-fsync", daemon=True)
            self._bg.start()

    def _sync_loop(self, fd: int) -> None:
        """Background: fsync ``fd`` each time a chunk was written, until close()."""
        while True:
            self._bg_wanted.wait()
            self._bg_wanted.clear()
            if self._bg_stop:
                return
            with contextlib.suppress(OSError):
                os.fsync(fd)

    def _line(self, obj: dict[str, Any]) -> None:
        try:
            self._fh.write(orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY) + b"\n")
            self._fh.flush()
            if self._fsync and self.path != io.STDIO:
                os.fsync(self._fh.fileno())
        except OSError as exc:
            raise RuntimeFailure(f"{self.path}: cannot write: {exc.strerror or exc}") from None

    def write_chunk(self, columns: dict[str, Any]) -> None:
        """Write one chunk. ``columns`` maps every name in CHUNK_COLUMNS to a list or numpy array
        (numpy arrays are serialised directly; use object arrays or lists where nulls occur)."""
        n = len(columns["t_s"])
        if n == 0:
            return
        obj: dict[str, Any] = {"type": "chunk", "seq": self._seq}
        for name in CHUNK_COLUMNS:
            col = columns[name]
            if len(col) != n:
                raise ValueError(f"chunk column {name} has {len(col)} entries, expected {n}")
            obj[name] = col
        self._line(obj)
        self._seq += 1
        self.frames += n

    def write_chunk_arrays(self, arrays: ChunkArrays) -> None:
        """Write one chunk from numpy columns (the fast path: no Python object per frame).

        The line is the same JSON as :meth:`write_chunk` writes, with space padding between tokens
        (valid JSON) so that every column can be formatted by numpy in fixed width."""
        n = len(arrays.t_s)
        if n == 0:
            return
        self._raw_line(encode_chunk_parts(self._seq, arrays))
        self._seq += 1
        self.frames += n

    def _raw_line(self, parts: list[Any]) -> None:
        try:
            self._fh.writelines(parts)
            self._fh.flush()
            if self._fsync and self.path != io.STDIO:
                os.fsync(self._fh.fileno())
            elif self._bg_wanted is not None:
                self._bg_wanted.set()
        except OSError as exc:
            raise RuntimeFailure(f"{self.path}: cannot write: {exc.strerror or exc}") from None

    def rewrite_header(self, header: CaptureHeader) -> bool:
        """Replace the header line in place (an ``atomic`` writer, before close): True when done;
        False when the output cannot be rewritten (stdout, a pipe) or ``header`` does not fit in
        the line written (its length plus ``header_room``)."""
        line = orjson.dumps(header.model_dump(mode="json"), option=orjson.OPT_SERIALIZE_NUMPY)
        if self._tmp is None or len(line) > self._header_len or self._fh.closed:
            return False
        try:
            self._fh.flush()
            os.pwrite(self._fh.fileno(), line.ljust(self._header_len), 0)
        except OSError as exc:
            raise RuntimeFailure(f"{self.path}: cannot write: {exc.strerror or exc}") from None
        return True

    def write_trailer(self, trailer: CaptureTrailer) -> None:
        self._line(trailer.model_dump(mode="json"))

    def close(self, commit: bool = True) -> None:
        """Flush and close; an ``atomic`` writer then renames its file over the output
        (``commit``) or removes it. A failure to write -> RuntimeFailure (the output untouched)."""
        if self._bg is not None:
            self._bg_stop = True
            self._bg_wanted.set()
            self._bg.join()
            self._bg = None
        tmp, self._tmp = self._tmp, None
        try:
            if self.path != io.STDIO and not self._fh.closed:
                if not self._fsync:
                    with contextlib.suppress(OSError):
                        self._fh.flush()
                        os.fsync(self._fh.fileno())
                self._fh.close()
            if tmp is not None and commit:
                os.replace(tmp, self._final)
                output.fsync_dir(self._final.parent)
                tmp = None
        except OSError as exc:
            raise RuntimeFailure(f"{self.path}: cannot write: {exc.strerror or exc}") from None
        finally:
            if tmp is not None:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)

    def __enter__(self) -> CaptureWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _validate_line(model: type[BaseModel], obj: Any, name: str, lineno: int) -> Any:
    return io.validate(model, obj, f"{name}: line {lineno}")


def iter_capture(path: str | os.PathLike[str], status: CaptureStatus,
                 validate_chunks: bool = True) -> Iterator[dict[str, list[Any]]]:
    """Yield each chunk's columns (a dict of lists) in order, filling ``status`` as it goes.

    The input is opened once (a FIFO or ``<(...)`` works; its SHA-256 is taken while it is read,
    :func:`pixart_cli.io.sha256_file`). The header and trailer are checked with their models,
    every chunk with :func:`pixart_cli.formats.chunk.check_chunk`, the one chunk check of every
    reader (``validate_chunks`` is kept for callers; chunks are always checked). Binary data
    (``/dev/zero``, random bytes) is refused at the first line, a line longer than
    :data:`pixart_cli.formats.source.MAX_LINE_BYTES` before it is read whole.
    Raises InvalidInput naming file and line for anything but a torn *last* line.
    """
    with io.open_input(path) as src:
        yield from iter_capture_source(src, status)


def iter_capture_source(src: Any, status: CaptureStatus) -> Iterator[dict[str, list[Any]]]:
    """:func:`iter_capture` of an input already opened with :func:`pixart_cli.io.open_input`
    (bytes it handed back with ``unread`` come first)."""
    name = src.name
    status.size_bytes = src.size_bytes
    with io.gzip_errors(src.path):
        pending: tuple[int, bytes] | None = None
        for lineno, raw in src.lines():
            status.bytes_read = src.raw_bytes_read
            if pending is not None:
                yield from _handle(pending, status, name, True, last=False)
            pending = (lineno, raw)
        if pending is None:
            raise InvalidInput(f"{name}: empty file, expected a capture (JSON Lines)")
        yield from _handle(pending, status, name, True, last=True)
    if status.header is None:
        raise InvalidInput(f"{name}: line 1: expected a capture header line")


def _handle(item: tuple[int, bytes], status: CaptureStatus, name: str, _full: bool,
            last: bool) -> Iterator[dict[str, list[Any]]]:
    lineno, raw = item
    if not raw.strip():
        return
    try:
        obj = orjson.loads(raw)
    except orjson.JSONDecodeError as exc:
        if last and not raw.endswith(b"\n"):
            status.torn_last_line = True
            return
        if last and status.header is not None:
            status.torn_last_line = True
            return
        if status.header is None:
            raise InvalidInput(f"{name}: {_not_a_capture(raw)}") from None
        raise InvalidInput(f"{name}: line {lineno}: not valid JSON: {exc.msg}") from None
    if status.header is None and isinstance(obj, dict) and "schema_version" in obj \
            and obj.get("type") != "header":
        raise InvalidInput(f"{name}: expected a capture (pixart.capture/1 JSON Lines from "
                           f"`pixart capture`), got a {obj['schema_version']} file")
    if not isinstance(obj, dict) or "type" not in obj:
        raise InvalidInput(f"{name}: line {lineno}: expected an object with a 'type' key")
    kind = obj["type"]
    if status.header is None:
        if kind != "header":
            raise InvalidInput(f"{name}: line {lineno}: expected the header line first, got {kind!r}")
        status.header = _validate_line(CaptureHeader, obj, name, lineno)
        return
    if status.trailer is not None:
        raise InvalidInput(f"{name}: line {lineno}: data after the trailer line")
    if kind == "chunk":
        check_chunk(obj, f"{name}: line {lineno}")
        status.chunks += 1
        status.frames += len(obj["t_s"])
        yield obj
    elif kind == "trailer":
        status.trailer = _validate_line(CaptureTrailer, obj, name, lineno)
    else:
        raise InvalidInput(f"{name}: line {lineno}: type: unknown line type {kind!r}, "
                           "expected header, chunk or trailer")


def _not_a_capture(first_line: bytes) -> str:
    """Why a file whose first line is not JSON is not a capture, in words a user can act on."""
    text = first_line.strip()
    if text.startswith((b"(", b"date ", b"LOGG")) or b"#" in text[:40]:
        hint = "it looks like a CAN log: run `pixart capture --from-log FILE -o raw.json` first"
    elif text[:1] in (b"{", b"["):
        hint = "it looks like a whole-document JSON file (blinks, sets, result, ...), not a capture"
    else:
        hint = "the first line is not JSON"
    return f"not a capture file (JSON Lines written by `pixart capture`): {hint}"


def read_capture(path: str | os.PathLike[str]) -> tuple[CaptureStatus, list[dict[str, list[Any]]]]:
    """Read a whole capture into memory (small files, tests). Large files: use iter_capture."""
    status = CaptureStatus()
    chunks = list(iter_capture(path, status))
    return status, chunks


def is_capture(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a capture file: its first line is a JSON ``{"type": "header", ...}``.

    Reads one line only (gzip by magic bytes); a pipe or stdin can still be read whole afterwards
    (:mod:`pixart_cli.formats.source` keeps its first bytes). A missing or unreadable file is
    InvalidInput naming it; any other content (a JSON document, a CAN log) is False.
    """
    with io.open_input(path) as src, io.gzip_errors(path):
        line = src.stream.readline(1 << 20)
    return is_capture_header(line)


def is_capture_header(line: bytes) -> bool:
    """Whether one line is a capture's header line."""
    try:
        obj = orjson.loads(line)
    except orjson.JSONDecodeError:
        return False
    return isinstance(obj, dict) and obj.get("type") == "header"
