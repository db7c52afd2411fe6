"""The one check of a capture chunk line's values, used by every reader of ``raw.json``.

``pixart validate``, ``filter`` and ``localize`` read chunks through
:func:`pixart_cli.formats.capture.iter_capture`, which calls :func:`check_chunk` on every chunk:
a chunk that one of them accepts, all accept; one that one rejects, all reject with the same
message (exit 3, naming file, line and the column entry). The rules are those of the writer
(:class:`pixart_cli.formats.capture.CaptureWriter`) and of the chunk model
(:class:`pixart_cli.models.capture.CaptureChunk`), with the ranges the decoders can produce:

- keys: ``type``, ``seq`` and the ten columns, no others; ``seq`` an integer >= 0;
- every column a list of one entry per frame (``t_s``'s length);
- ``t_s`` finite numbers within +-1e10 s (Unix time to the year 2286, or relative time);
- ``can_id`` integers 0..2^29-1 (11 or 29 bit ids); ``dlc`` integers 0..8;
- ``data`` hex strings of 2 x ``dlc`` digits;
- ``camera_id`` an integer 0..2^29-1 or null, ``slot`` 0..3 or null, null together;
- ``xa ya xb yb`` integers 0..65535 or null, each pair null together.

JSON integers only where the model says int (``5.0``, ``true`` or ``"5"`` are refused).
"""

from __future__ import annotations

import itertools
import operator
import re
from typing import Any

import numpy as np

from pixart_cli.errors import InvalidInput

CHUNK_COLUMNS = ("t_s", "can_id", "dlc", "data", "camera_id", "slot", "xa", "ya", "xb", "yb")
KEYS = frozenset(("type", "seq", *CHUNK_COLUMNS))
T_ABS_MAX_S = 1e10
ID_MAX = (1 << 29) - 1
POINT_MAX = 65_535

_NONE = type(None)
_INT = frozenset((int,))
_INT_NULL = frozenset((int, type(None)))
_NUMBER = frozenset((int, float))
_HEX = re.compile(r"[0-9A-Fa-f]*")
# column -> (allowed Python types, lowest, highest, what a good entry is)
_RULES: dict[str, tuple[frozenset[type], float, float, str]] = {
    "t_s": (_NUMBER, -T_ABS_MAX_S, T_ABS_MAX_S, "a finite time within +-1e10 s"),
    "can_id": (_INT, 0, ID_MAX, "an integer CAN id 0..2^29-1"),
    "dlc": (_INT, 0, 8, "an integer 0..8"),
    "camera_id": (_INT_NULL, 0, ID_MAX, "an integer camera id or null"),
    "slot": (_INT_NULL, 0, 3, "an integer slot 0..3 or null"),
    "xa": (_INT_NULL, 0, POINT_MAX, "an integer pixel 0..65535 or null"),
    "ya": (_INT_NULL, 0, POINT_MAX, "an integer pixel 0..65535 or null"),
    "xb": (_INT_NULL, 0, POINT_MAX, "an integer pixel 0..65535 or null"),
    "yb": (_INT_NULL, 0, POINT_MAX, "an integer pixel 0..65535 or null"),
}
_PAIRS = (("camera_id", "slot"), ("xa", "ya"), ("xb", "yb"))


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _bad(where: str, col: str, i: int, value: Any, want: str) -> InvalidInput:
    return InvalidInput(f"{where}: {col}[{i}]: expected {want}, got {_shown(value)}")


def _numeric(col: str, values: list[Any], where: str) -> np.ndarray | None:
    """Check one numeric column (every entry of an allowed type and within range); returns its
    null mask (None when no entry is null)."""
    allowed, lo, hi, want = _RULES[col]
    types = set(map(type, values))
    if not types <= allowed:
        i = next(i for i, v in enumerate(values) if type(v) not in allowed)
        raise _bad(where, col, i, values[i], want)
    null: np.ndarray | None = None
    present = values
    if _NONE in types:
        null = np.fromiter(map(operator.is_, values, itertools.repeat(None)), dtype=bool, count=len(values))
        present = [v for v in values if v is not None]
    if present and not (lo <= min(present) and max(present) <= hi):   # NaN cannot be parsed from JSON
        i = next(i for i, v in enumerate(values) if v is not None and not lo <= v <= hi)
        raise _bad(where, col, i, values[i], want)
    return null


def check_chunk(obj: dict[str, Any], where: str) -> None:
    """InvalidInput (``where`` names file and line) unless ``obj`` is a valid chunk line."""
    extra = set(obj) - KEYS
    if extra:
        raise InvalidInput(f"{where}: {sorted(map(str, extra))[0]}: unknown key (not part of a chunk)")
    for key in ("seq", *CHUNK_COLUMNS):
        if key not in obj:
            raise InvalidInput(f"{where}: {key}: missing required field (chunk is missing column {key!r})"
                               if key != "seq" else f"{where}: seq: missing required field")
    seq = obj["seq"]
    if type(seq) is not int or seq < 0:
        raise InvalidInput(f"{where}: seq: expected an integer >= 0, got {_shown(seq)}")
    for col in CHUNK_COLUMNS:
        if type(obj[col]) is not list:
            raise InvalidInput(f"{where}: {col}: expected a list, got {_shown(obj[col])}")
    n = len(obj["t_s"])
    for col in CHUNK_COLUMNS:
        if len(obj[col]) != n:
            raise InvalidInput(f"{where}: {col}: expected {n} entries (one per frame), got {len(obj[col])}")
    nulls = {col: _numeric(col, obj[col], where) for col in _RULES}
    for a, b in _PAIRS:
        na, nb = nulls[a], nulls[b]
        if na is None and nb is None:
            continue
        odd = (na if na is not None else np.zeros(n, bool)) != (nb if nb is not None else np.zeros(n, bool))
        if odd.any():
            i = int(np.flatnonzero(odd)[0])
            raise InvalidInput(f"{where}: {a}[{i}], {b}[{i}]: expected both null or neither, got "
                               f"{_shown(obj[a][i])}, {_shown(obj[b][i])}")
    _check_data(obj["data"], np.array(obj["dlc"], dtype=np.int64), where)


def _check_data(data: list[Any], dlc: np.ndarray, where: str) -> None:
    want = "a hex string of 2 x dlc digits"
    if not set(map(type, data)) <= {str}:
        i = next(i for i, v in enumerate(data) if type(v) is not str)
        raise _bad(where, "data", i, data[i], want)
    lens = np.fromiter(map(len, data), dtype=np.int64, count=len(data))
    wrong = lens != 2 * dlc.astype(np.int64)
    if wrong.any():
        i = int(np.flatnonzero(wrong)[0])
        raise _bad(where, "data", i, data[i], f"{want} (dlc {int(dlc[i])})")
    if not _HEX.fullmatch("".join(data)):
        i = next(i for i, v in enumerate(data) if not _HEX.fullmatch(v))
        raise _bad(where, "data", i, data[i], want)
