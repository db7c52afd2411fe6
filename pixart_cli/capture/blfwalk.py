"""Whether a BLF log is cut short, judged from the bytes python-can's reader reads (no second pass).

python-can's BLF reader stops quietly at a file's end, whatever it had still to read. :class:`BlfWalk`
is the binary stream handed to that reader: it passes the bytes through and walks the file's
top-level objects as they go by (log containers, each a LOBJ header with its size), so a pipe or
``<(...)`` is judged as a file is, from the one handle it is read through. At the end,
:meth:`BlfWalk.verdict` says why the file is cut, or None: a last object that ends past the end,
an object header cut, a file shorter than the size its header states (written when the logger
closed the file), or a header that still has the size of the header alone (python-can's writer
killed before stop(): the messages it still buffered are missing). A size of 0 is not compared.
"""

from __future__ import annotations

from typing import IO, Any


class BlfWalk:
    """A read-only binary stream over ``fh`` that walks BLF objects as they are read."""

    def __init__(self, fh: IO[bytes]) -> None:
        from can.io.blf import FILE_HEADER_STRUCT, OBJ_HEADER_BASE_STRUCT

        self._fh = fh
        self._file_header = FILE_HEADER_STRUCT
        self._obj_header = OBJ_HEADER_BASE_STRUCT
        self.total = 0                        # bytes read so far
        self._head = bytearray()              # the file header
        self._next: int | None = None         # offset of the next object header
        self._obj = bytearray()               # bytes of that header seen so far
        self._last: tuple[int, int] | None = None   # (offset, size) of the last object
        self._count = 0
        self._stated = self._objects = self._header_size = 0
        self._foreign = False                 # not a LOBJ walk: not ours to judge

    # -- the stream python-can reads -----------------------------------------------------------
    def read(self, n: int = -1) -> bytes:
        data = self._fh.read(n)
        if data:
            self._feed(data)
        return data

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return False

    def close(self) -> None:
        """The handle belongs to whoever opened it (python-can's reader calls this at its end)."""

    def drain(self) -> None:
        """Read (and walk) what the reader left unread, up to the end."""
        while self.read(1 << 20):
            pass

    # -- the walk --------------------------------------------------------------------------------
    def _feed(self, data: bytes) -> None:
        start = self.total
        self.total += len(data)
        fsize = self._file_header.size
        if len(self._head) < fsize:
            self._head += data[:fsize - len(self._head)]
            if len(self._head) == fsize:
                fields = self._file_header.unpack(bytes(self._head))
                self._header_size, self._stated, self._objects = int(fields[1]), int(fields[10]), int(fields[12])
                self._next = self._header_size
                if self._next < fsize:
                    self._foreign = True
        osize = self._obj_header.size
        while self._next is not None and not self._foreign:
            lo = self._next + len(self._obj) - start
            if lo >= len(data):
                return
            self._obj += data[lo:lo + osize - len(self._obj)]
            if len(self._obj) < osize:
                return
            signature, _, _, size, _ = self._obj_header.unpack(bytes(self._obj))
            if signature != b"LOBJ" or size < osize:
                self._foreign = True
                return
            self._last = (self._next, int(size))
            self._count += 1
            self._next += int(size) + int(size) % 4
            self._obj = bytearray()

    def verdict(self) -> str | None:
        """Why the file read (to its end) is cut short, or None when it is whole."""
        if len(self._head) < self._file_header.size:
            return f"file header cut at byte {len(self._head)}"
        if self._foreign:
            return None
        if self._obj:
            return f"object {self._count + 1}'s header cut at byte {self.total}"
        if self._last is not None and self._last[0] + self._last[1] > self.total:
            pos, size = self._last
            return (f"log container {self._count} (at byte {pos}, {size} bytes) is cut short"
                    + (f"; the file's header says {self._stated} bytes" if self._stated > self._header_size else ""))
        if self._stated and self.total < self._stated:
            return (f"the file ends at byte {self.total}, its header says {self._stated} bytes "
                    f"({self._objects} objects)")
        if 0 < self._stated <= self._header_size < self.total:
            return (f"the logger did not close the file (its header still says {self._stated} bytes, "
                    f"{self._objects} objects): the logging may have gone on past its end")
        return None


def walk_stream(fh: Any) -> str | None:
    """:meth:`BlfWalk.verdict` of a whole binary stream."""
    walk = BlfWalk(fh)
    walk.drain()
    return walk.verdict()
