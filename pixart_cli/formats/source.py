"""Reading an input once, from one handle (the machinery under :mod:`pixart_cli.io`'s readers).

An input (a regular file, a FIFO, a ``<(...)`` process substitution, stdin) is opened once; its
bytes *as stored* are hashed while they are read (the SHA-256 for provenance needs no second
pass, which a pipe could not give), the gzip magic is sniffed from the first buffered bytes, and
the decompressed stream is read in pieces under a size cap. What cannot be a file is refused at
open: a character or block device (``/dev/zero``, ``/dev/urandom``) or a socket; a pipe or FIFO is
read.

A reader that only sniffs an input and closes it (``is_capture``, a log-format probe) would lose
the bytes of a pipe; the first bytes of a pipe or stdin (up to :data:`TAPE_BYTES`) are therefore
kept, and an input closed before its end is *parked*: the next :func:`open_source` of the same
path continues the same handle from byte 0 (the kept bytes, then the rest of the pipe).
"""

from __future__ import annotations

import contextlib
import hashlib
import io as _stdio
import os
import re
import stat
import sys
from dataclasses import dataclass
from typing import IO, Any

from pixart_cli import heap
from pixart_cli.errors import InvalidInput

STDIO = "-"
MAX_DOCUMENT_BYTES = 512 * 1024 * 1024
"""Largest whole-document JSON input (rig, blinks, sets, job, job data, result, points, plan)."""
MAX_LINE_BYTES = 128 * 1024 * 1024
"""Longest line of a JSON Lines input (a capture chunk of 65,536 frames is ~6 MB)."""
PIECE_BYTES = 1 << 20
TAPE_BYTES = 4 << 20
"""First bytes of a pipe or stdin kept so that a sniffing reader can hand the input on."""
GZIP_MAGIC = b"\x1f\x8b"

# bytes that cannot occur anywhere in JSON text (control characters other than tab, LF, CR: they
# are invalid inside strings and outside them; UTF-8 multi-byte sequences never hold bytes < 0x80)
_NOT_JSON_BYTES = bytes([*range(0x00, 0x09), 0x0b, 0x0c, *range(0x0e, 0x20)])
_NOT_JSON_TEXT = re.compile(b"[" + re.escape(_NOT_JSON_BYTES) + b"]")
_JSON_START = frozenset(b'{["-0123456789tfn')


def name_of(path: str | os.PathLike[str]) -> str:
    return "<stdin>" if str(path) == STDIO else str(path)


def _key(path: str | os.PathLike[str]) -> str:
    text = os.fspath(path)
    return STDIO if text == STDIO else os.path.abspath(text)


@dataclass
class _Digest:
    ident: tuple[int, ...] | None   # the node read (:func:`_ident`); None: stdin
    hexdigest: str


_DIGESTS: dict[str, _Digest] = {}
_PARKED: dict[str, _Source] = {}


def _ident(st: os.stat_result) -> tuple[int, ...]:
    """Which node (and, for a regular file, which content) was read: (dev, ino, size, mtime_ns) of a
    regular file, (dev, ino) of a pipe (a FIFO made again, or another ``<(...)``, is another)."""
    if stat.S_ISREG(st.st_mode):
        return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
    return (st.st_dev, st.st_ino)


class _Source(_stdio.RawIOBase):
    """The raw bytes of one input as stored: hashed as they are read; the first bytes of a pipe
    kept (the tape) so that the input can be parked and read again from byte 0."""

    def __init__(self, fh: Any, key: str, ident: tuple[int, ...] | None, owned: bool,
                 regular: bool = False) -> None:
        super().__init__()
        self._fh = fh
        # one read of what is there (a pipe streams): a buffered handle's readinto would wait
        # for the whole buffer (stdin is one); a raw file's readinto is one read already
        self._read_into = getattr(fh, "readinto1", None) or fh.readinto
        self.key = key
        self.ident = ident
        self.owned = owned                        # close the handle at the end (not stdin)
        self._hash = hashlib.sha256()
        self.eof = False
        self.nbytes = 0
        self._tape: bytearray | None = None if regular else bytearray()
        self._replay = memoryview(b"")
        self._pending = bytearray()

    def head(self, n: int) -> bytes:
        """The first ``n`` bytes not yet delivered (fewer at the end), read but not consumed."""
        while len(self._pending) < n and not self.eof:
            block = bytearray(n - len(self._pending))
            got = self._fh_read(block)
            self._pending += block[:got]
        return bytes(self._replay[:n]) if len(self._replay) >= n else bytes(self._pending[:n])

    def readable(self) -> bool:
        return True

    def readinto(self, b: Any) -> int:
        view = memoryview(b).cast("B")
        for held in ("_replay", "_pending"):
            buf = getattr(self, held)
            if len(buf):
                n = min(len(view), len(buf))
                view[:n] = buf[:n]
                setattr(self, held, buf[n:] if held == "_replay" else bytearray(buf[n:]))
                return n
        return self._fh_read(view)

    def _fh_read(self, view: Any) -> int:
        if self.eof:
            return 0
        n = self._read_into(view)
        if n is None:       # a non-blocking handle with nothing ready: not the end
            return None     # type: ignore[return-value]
        if n == 0:
            self.eof = True
            _DIGESTS[self.key] = _Digest(self.ident, self._hash.hexdigest())
            return 0
        got = memoryview(view)[:n]
        self._hash.update(got)
        self.nbytes += n
        if self._tape is not None:
            if len(self._tape) + n <= TAPE_BYTES:
                self._tape += got
            else:
                self._tape = None
        return n

    def rewindable(self) -> bool:
        return self._tape is not None

    def rewind(self) -> None:
        """Serve every byte read so far again from the start (a parked pipe reopened)."""
        assert self._tape is not None
        self._replay = memoryview(bytes(self._tape))
        self._pending = bytearray()

    def release(self) -> None:
        if self.owned:
            with contextlib.suppress(OSError):
                self._fh.close()
        with contextlib.suppress(OSError, ValueError):
            super().close()


def _stdin_raw() -> Any:
    return getattr(sys.stdin, "buffer", sys.stdin)


def _open_raw(path: str | os.PathLike[str]) -> _Source:
    key = _key(path)
    parked = _PARKED.pop(key, None)
    if parked is not None and (key != STDIO or parked._fh is _stdin_raw()):
        parked.rewind()
        return parked
    if parked is not None:
        parked.release()
    if key == STDIO:
        return _Source(_stdin_raw(), key, None, owned=False)
    name = name_of(path)
    try:
        st = os.stat(path)
        kind = st.st_mode
        if stat.S_ISDIR(kind):
            raise InvalidInput(f"{name}: is a directory, expected a file")
        if stat.S_ISCHR(kind) or stat.S_ISBLK(kind):
            raise InvalidInput(f"{name}: is a {'character' if stat.S_ISCHR(kind) else 'block'} device, "
                               f"not a file: copy what you need into a file, or pipe it in (`-`)")
        if stat.S_ISSOCK(kind):
            raise InvalidInput(f"{name}: is a socket, not a file")
        fh = open(path, "rb", buffering=0)  # noqa: SIM115 - closed by release()
        st = os.fstat(fh.fileno())      # the node actually opened (it may have been replaced)
        if not (stat.S_ISREG(st.st_mode) or stat.S_ISFIFO(st.st_mode)):
            fh.close()
            raise InvalidInput(f"{name}: not a regular file or a pipe")
    except FileNotFoundError:
        raise InvalidInput(f"{name}: no such file") from None
    except IsADirectoryError:
        raise InvalidInput(f"{name}: is a directory, expected a file") from None
    except OSError as exc:
        raise InvalidInput(f"{name}: cannot read: {exc.strerror or exc}") from None
    return _Source(fh, key, _ident(st), owned=True, regular=stat.S_ISREG(st.st_mode))


def not_json_text_at(data: bytes | bytearray | memoryview) -> int | None:
    """Offset of the first byte that cannot be in JSON text (a NUL, a control character), or None."""
    raw = bytes(data) if isinstance(data, memoryview) else data   # (a memoryview has no translate)
    if len(raw.translate(None, _NOT_JSON_BYTES)) == len(raw):
        return None   # none there: one pass in C (~6x faster than the search on a 1 MiB piece)
    m = _NOT_JSON_TEXT.search(raw)
    return m.start() if m else None


class Source:
    """One opened input: ``stream`` is its (decompressed) binary stream; ``gzip`` whether it was
    gzip. Bytes handed back with :meth:`unread` come first in :meth:`read_all` and :meth:`lines`."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = path
        self.name = name_of(path)
        self._src = _open_raw(path)
        try:
            self.gzip = self._src.head(2) == GZIP_MAGIC
        except OSError as exc:
            self._src.release()
            raise InvalidInput(f"{self.name}: cannot read: {exc.strerror or exc}") from None
        self._front = b""
        buffered = _stdio.BufferedReader(self._src, PIECE_BYTES)
        self._buffered = buffered
        if self.gzip:
            import gzip

            self.stream: IO[bytes] = gzip.GzipFile(fileobj=buffered, mode="rb")  # type: ignore[assignment]
        else:
            self.stream = buffered

    @property
    def size_bytes(self) -> int | None:
        """The size of the input as stored (compressed for gzip) when it is a regular file, else
        None (a pipe, a FIFO, stdin): what :attr:`raw_bytes_read` goes up to."""
        ident = self._src.ident
        return int(ident[2]) if ident is not None and len(ident) == 4 else None

    @property
    def raw_bytes_read(self) -> int:
        """Bytes of the input as stored read so far (read ahead of what was handed out by at most
        a buffer): a regular file's progress is this over :attr:`size_bytes`."""
        return int(self._src.nbytes)

    # -- reading -------------------------------------------------------------------------------
    def unread(self, data: bytes) -> None:
        self._front = data + self._front

    def _take_front(self) -> bytes:
        data, self._front = self._front, b""
        return data

    def read_all(self, max_bytes: int = MAX_DOCUMENT_BYTES, json_text: bool = False) -> bytes:
        """The rest of the (decompressed) stream; more than ``max_bytes`` -> InvalidInput. With
        ``json_text``, a byte that cannot be JSON (NUL, control character: ``/dev/zero``, random or
        binary data) or a first character that cannot start JSON is refused at the first piece
        that holds it, before anything more is read."""
        parts: list[bytes] = []
        size = 0
        started = not json_text
        front = self._take_front()
        while True:
            piece, front = front or self.stream.read(PIECE_BYTES), b""
            if not piece:
                break
            if json_text:
                at = not_json_text_at(piece)
                if at is not None:
                    raise InvalidInput(f"{self.name}: not JSON: byte 0x{piece[at]:02x} at offset "
                                       f"{size + at} (binary data, not a text file)")
                if not started:
                    started = self._check_json_start(b"".join(parts), piece)
            size += len(piece)
            if size > max_bytes:
                raise InvalidInput(f"{self.name}: larger than {max_bytes >> 20} MiB, more than any "
                                   "file of this kind; refusing to read it whole")
            parts.append(piece)
        return b"".join(parts)

    def _check_json_start(self, before: bytes, piece: bytes) -> bool:
        """Whether JSON has started (a non-blank character seen); InvalidInput when that character
        cannot start a JSON value (a CAN log, a text file given for a JSON document)."""
        text = piece.lstrip()
        if not text:
            return False
        if text[0] not in _JSON_START and text[:3] != b"\xef\xbb\xbf":
            done = before + piece[:len(piece) - len(text)]
            line = done.count(b"\n") + 1
            col = len(done) - (done.rfind(b"\n") + 1) + 1
            raise InvalidInput(f"{self.name}: line {line} column {col}: not valid JSON: unexpected "
                               f"character {chr(text[0])!r}" if text[0] < 0x80 else
                               f"{self.name}: line {line} column {col}: not valid JSON: unexpected "
                               f"byte 0x{text[0]:02x}")
        return True

    def lines(self, max_line: int = MAX_LINE_BYTES) -> Any:
        """(line number, bytes with its newline) of each line; a line longer than ``max_line`` ->
        InvalidInput. The first line is refused at its first piece when it holds bytes that
        cannot be JSON text (binary data)."""
        stream = self.stream
        lineno = 0
        front = self._take_front()
        while True:
            if front:
                piece = front
                if not piece.endswith(b"\n"):
                    piece += stream.readline(PIECE_BYTES)
                front = b""
            else:   # the first line in pieces (binary refused early), then whole lines up to the cap
                piece = stream.readline(PIECE_BYTES if lineno == 0 else max_line + 1)
            if not piece:
                return
            lineno += 1
            if lineno == 1:
                self._check_text(piece[:PIECE_BYTES], lineno)
                if not piece.endswith(b"\n") and len(piece) >= PIECE_BYTES:
                    piece = self._long_line(piece, lineno, max_line)
            elif len(piece) > max_line:
                raise self._too_long(lineno, max_line)
            yield lineno, piece

    def _check_text(self, piece: bytes, lineno: int) -> None:
        at = not_json_text_at(piece)
        if at is not None:
            raise InvalidInput(f"{self.name}: line {lineno}: not JSON: byte 0x{piece[at]:02x} at "
                               f"column {at + 1} (binary data, not a text file)")

    def _too_long(self, lineno: int, max_line: int) -> InvalidInput:
        return InvalidInput(f"{self.name}: line {lineno}: longer than {max_line >> 20} MiB, more than "
                            "any line of this kind; refusing to read it")

    def _long_line(self, piece: bytes, lineno: int, max_line: int) -> bytes:
        parts = [piece]
        size = len(piece)
        self._check_text(piece, lineno)
        while not parts[-1].endswith(b"\n"):
            more = self.stream.readline(PIECE_BYTES)
            if not more:
                break
            self._check_text(more, lineno)
            size += len(more)
            if size > max_line:
                raise self._too_long(lineno, max_line)
            parts.append(more)
        return b"".join(parts)

    # -- the end -------------------------------------------------------------------------------
    @property
    def complete(self) -> bool:
        """Whether every stored byte was read (the digest is then known)."""
        return self._src.eof

    def close(self) -> None:
        """Close the input; a pipe or stdin closed before its end (a sniffing reader) is parked
        for the next open of the same path, which reads it again from byte 0."""
        src = self._src
        if src.rewindable():
            left = True
            if src.eof and not self._front:     # nothing left to block on: did the reader finish?
                try:
                    left = bool(self.stream.read(1))
                except (OSError, EOFError, ValueError):
                    left = False
            if left:
                with contextlib.suppress(ValueError, OSError):
                    self._buffered.detach()     # keeps the source open for the next reader
                _PARKED[src.key] = src
                return
        src.release()

    def __enter__(self) -> Source:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_source(path: str | os.PathLike[str]) -> Source:
    """Open an input once (:class:`Source`); failures -> InvalidInput naming it. A command's first
    input settles its heap (:func:`pixart_cli.heap.settle`: what it imported is frozen)."""
    heap.settle()
    return Source(path)


def known_sha256(path: str | os.PathLike[str]) -> str | None:
    """Hex SHA-256 of an input as stored when this process read it to its end (and, for a regular
    file, it is unchanged since), else None."""
    key = _key(path)
    rec = _DIGESTS.get(key)
    if rec is None:
        return None
    if rec.ident is None:
        return rec.hexdigest
    try:
        st = os.stat(path)
    except OSError:
        return None
    return rec.hexdigest if _ident(st) == rec.ident else None


def is_regular(path: str | os.PathLike[str]) -> bool:
    try:
        return stat.S_ISREG(os.stat(path).st_mode)
    except OSError:
        return False
