"""The PixArt camera CAN protocol: ids, payloads and the absent-point rule.

``camera_id = (id - base) // 2``; an even offset carries points 0 and 1, an odd offset points 2 and 3.
The payload is DLC 8, four big-endian uint16: x_a, y_a, x_b, y_b. A point is absent (by the original
reader's rule ``y1023``) when y == 1023. See REFERENCE.md section 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

ABSENT = 1023
SLOTS = 4


@dataclass(frozen=True)
class Mapping:
    """A rig's CAN mapping."""

    base_id: int = 0x64
    n_cameras: int = 16
    absent_rule: str = "y1023"

    def can_id(self, camera_id: int, slot_pair: int) -> int:
        """Arbitration id of ``camera_id``'s frame carrying slots ``2*slot_pair`` and ``+1``."""
        return self.base_id + 2 * camera_id + slot_pair

    def is_camera_id(self, can_id: int) -> bool:
        return self.base_id <= can_id < self.base_id + 2 * self.n_cameras


def is_absent(x: NDArray[np.int64] | int, y: NDArray[np.int64] | int, rule: str = "y1023") -> NDArray[np.bool_] | bool:
    """True where a point slot is empty under ``rule`` (y1023, xy1023 or none)."""
    if rule == "y1023":
        return np.asarray(y) == ABSENT
    if rule == "xy1023":
        return (np.asarray(x) == ABSENT) & (np.asarray(y) == ABSENT)
    if rule == "none":
        return np.zeros(np.shape(y), dtype=bool)
    raise ValueError(f"unknown absent rule {rule!r}, choose one of y1023, xy1023, none")


def encode_payload(xa: int, ya: int, xb: int, yb: int) -> bytes:
    """Eight payload bytes for two points (use 1023 for an absent slot's y)."""
    for v in (xa, ya, xb, yb):
        if not 0 <= v <= 0xFFFF:
            raise ValueError(f"coordinate {v} does not fit in uint16")
    return bytes([xa >> 8, xa & 0xFF, ya >> 8, ya & 0xFF, xb >> 8, xb & 0xFF, yb >> 8, yb & 0xFF])


def decode_payload(data: bytes) -> tuple[int, int, int, int]:
    """(x_a, y_a, x_b, y_b) of an 8-byte payload; ValueError for another length."""
    if len(data) != 8:
        raise ValueError(f"expected 8 payload bytes, got {len(data)}")
    return (data[0] << 8 | data[1], data[2] << 8 | data[3], data[4] << 8 | data[5],
            data[6] << 8 | data[7])


def decode_ids(can_ids: NDArray[np.int64], base_id: int, n_ids: int | None = None
               ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
    """Vectorised id decode: (camera_id, first slot 0|2, is_camera) per frame.

    A camera id is ``base_id <= id < base_id + n_ids`` (``n_ids`` = :func:`decode_id_count`: two
    ids per camera; default any id >= base) and a standard 11-bit id. Capture (capture/sink.py)
    decodes with this function; for frames that are not camera frames, camera id and slot are
    meaningless (the caller masks them with is_camera)."""
    ids = np.asarray(can_ids, dtype=np.int64)
    offset = ids - base_id
    ok = offset >= 0
    if n_ids is not None:
        ok &= offset < n_ids
    ok &= ids <= 0x7FF
    return offset >> 1, (offset & 1) << 1, ok


def decode_payloads(data: NDArray[np.uint8]) -> NDArray[np.int64]:
    """(N, 8) payload bytes -> (N, 4) int coordinates x_a, y_a, x_b, y_b (big-endian uint16).

    The capture path's decode (capture/sink.py): the bytes are read as big-endian uint16 in place."""
    d = np.ascontiguousarray(data, dtype=np.uint8).reshape(-1, 8)
    return d.view(">u2").astype(np.int64)


def decode_id_count(n_cameras: int = 16) -> int:
    """How many consecutive ids from ``base`` are decoded as camera ids (two per camera)."""
    return 2 * max(int(n_cameras), 1)


def id_mask_filters(lo: int, hi: int, id_bits: int = 11) -> list[tuple[int, int]]:
    """The fewest ``(can_id, can_mask)`` acceptance pairs passing exactly the ids ``lo..hi`` inclusive.

    Each pair covers an aligned power-of-two block, so a frame passes when
    ``frame_id & mask == can_id & mask``. For 16 cameras at base 0x64 (ids 0x64..0x83) this gives
    064:7FC, 068:7F8, 070:7F0, 080:7FC (REFERENCE.md section 1).
    """
    full = (1 << id_bits) - 1
    if not 0 <= lo <= hi <= full:
        raise ValueError(f"id range {lo:#x}..{hi:#x} does not fit in {id_bits} bits")
    pairs: list[tuple[int, int]] = []
    while lo <= hi:
        size = 1
        while lo % (size * 2) == 0 and lo + size * 2 - 1 <= hi and size * 2 <= full + 1:
            size *= 2
        pairs.append((lo, full & ~(size - 1)))
        lo += size
    return pairs
