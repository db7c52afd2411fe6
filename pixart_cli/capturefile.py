"""Writing and reading the capture file (JSON Lines; layout in :mod:`pixart_cli.models.capture`).

The writer appends one chunk line per block of frames and flushes (and fsyncs) each, so a killed
capture loses at most the block in memory. The reader accepts a file without a trailer and a torn
last line, and reports both in :class:`CaptureStatus`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import orjson
from pydantic import BaseModel

from pixart_cli import io
from pixart_cli.errors import InvalidInput, RuntimeFailure
from pixart_cli.models.capture import CaptureChunk, CaptureHeader, CaptureTrailer

CHUNK_COLUMNS = ("t_s", "can_id", "dlc", "data", "camera_id", "slot", "xa", "ya", "xb", "yb")


@dataclass
class CaptureStatus:
    """What reading a capture found besides the frames."""

    header: CaptureHeader | None = None
    trailer: CaptureTrailer | None = None
    chunks: int = 0
    frames: int = 0
    torn_last_line: bool = False
    problems: list[str] = field(default_factory=list)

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

    def __init__(self, path: str | os.PathLike[str], header: CaptureHeader, fsync: bool = True) -> None:
        self.path = str(path)
        self._fsync = fsync
        self._seq = 0
        self.frames = 0
        try:
            if self.path == io.STDIO:
                import sys

                self._fh: IO[bytes] = sys.stdout.buffer
            else:
                Path(self.path).parent.mkdir(parents=True, exist_ok=True)
                self._fh = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise RuntimeFailure(f"{self.path}: cannot write: {exc.strerror or exc}") from None
        self._line(header.model_dump(mode="json"))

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

    def write_trailer(self, trailer: CaptureTrailer) -> None:
        self._line(trailer.model_dump(mode="json"))

    def close(self) -> None:
        if self.path != io.STDIO:
            self._fh.close()

    def __enter__(self) -> CaptureWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _validate_line(model: type[BaseModel], obj: Any, name: str, lineno: int) -> Any:
    return io.validate(model, obj, f"{name}: line {lineno}")


def iter_capture(path: str | os.PathLike[str], status: CaptureStatus,
                 validate_chunks: bool = False) -> Iterator[dict[str, list[Any]]]:
    """Yield each chunk's columns (a dict of lists) in order, filling ``status`` as it goes.

    The header is checked with its model; chunks are checked for equal column lengths, or with the
    full model when ``validate_chunks`` is true (slower; used by ``pixart validate``).
    Raises InvalidInput naming file and line for anything but a torn *last* line.
    """
    name = io.display_name(path)
    with _open_binary(path) as fh:
        lineno = 0
        pending: tuple[int, bytes] | None = None
        for raw in fh:
            lineno += 1
            if pending is not None:
                yield from _handle(pending, status, name, validate_chunks, last=False)
            pending = (lineno, raw)
        if pending is None:
            raise InvalidInput(f"{name}: empty file, expected a capture (JSON Lines)")
        yield from _handle(pending, status, name, validate_chunks, last=True)
    if status.header is None:
        raise InvalidInput(f"{name}: line 1: expected a capture header line")


def _handle(item: tuple[int, bytes], status: CaptureStatus, name: str, full: bool,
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
        raise InvalidInput(f"{name}: line {lineno}: not valid JSON: {exc.msg}") from None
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
        if full:
            _validate_line(CaptureChunk, obj, name, lineno)
        else:
            _check_columns(obj, name, lineno)
        status.chunks += 1
        status.frames += len(obj["t_s"])
        yield obj
    elif kind == "trailer":
        status.trailer = _validate_line(CaptureTrailer, obj, name, lineno)
    else:
        raise InvalidInput(f"{name}: line {lineno}: type: unknown line type {kind!r}, "
                           "expected header, chunk or trailer")


def _check_columns(obj: dict[str, Any], name: str, lineno: int) -> None:
    try:
        n = len(obj["t_s"])
        for col in CHUNK_COLUMNS:
            if len(obj[col]) != n:
                raise InvalidInput(f"{name}: line {lineno}: {col}: expected {n} entries, "
                                   f"got {len(obj[col])}")
    except (KeyError, TypeError) as exc:
        raise InvalidInput(f"{name}: line {lineno}: chunk is missing column {exc}") from None


class _open_binary:
    """Open a capture (``-`` = stdin, gzip by magic) for binary line iteration."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = path
        self.fh: IO[bytes] | None = None

    def __enter__(self) -> IO[bytes]:
        import gzip
        import sys

        name = io.display_name(self.path)
        if str(self.path) == io.STDIO:
            return sys.stdin.buffer
        try:
            with open(self.path, "rb") as probe:
                magic = probe.read(2)
            self.fh = gzip.open(self.path, "rb") if magic == b"\x1f\x8b" else open(self.path, "rb")  # noqa: SIM115
        except FileNotFoundError:
            raise InvalidInput(f"{name}: no such file") from None
        except OSError as exc:
            raise InvalidInput(f"{name}: cannot read: {exc.strerror or exc}") from None
        return self.fh

    def __exit__(self, *exc: object) -> None:
        if self.fh is not None:
            self.fh.close()


def read_capture(path: str | os.PathLike[str]) -> tuple[CaptureStatus, list[dict[str, list[Any]]]]:
    """Read a whole capture into memory (small files, tests). Large files: use iter_capture."""
    status = CaptureStatus()
    chunks = list(iter_capture(path, status))
    return status, chunks
