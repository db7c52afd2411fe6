"""A capture whose frames arrive but map to no camera of the rig: the ids seen, grouped as
base + 2 k, and the ``base_id`` / ``camera_id`` values that would fit (capture exits 3)."""

from __future__ import annotations

from pixart_cli.models.capture import CaptureTrailer
from pixart_cli.models.rig import Rig


def _ids_seen(trailer: CaptureTrailer, base_id: int) -> dict[int, int]:
    """Standard CAN id -> frames, for every id that is not a frame of a rig camera."""
    out: dict[int, int] = {}
    for key, n in trailer.unknown_ids.items():
        if len(key) <= 3:   # extended (29-bit) ids are 8 hex digits: not camera frames
            out[int(key, 16)] = out.get(int(key, 16), 0) + n
    for c in trailer.cameras:
        if c.seen and not c.in_rig and c.frames:
            for j in (0, 1):   # both ids of the camera; the split is not kept, count on the first
                cid = base_id + 2 * c.camera_id + j
                out[cid] = out.get(cid, 0) + (c.frames if j == 0 else 0)
    return out


def id_mismatch(trailer: CaptureTrailer, rig: Rig | None) -> str | None:
    """One line with the fix when frames arrived but none is a frame of a rig camera; else None."""
    if rig is None or trailer.frames <= 0:
        return None
    if any(c.seen and c.in_rig and c.frames for c in trailer.cameras):
        return None
    seen = _ids_seen(trailer, rig.can.base_id)
    if not seen:
        return None
    ids = sorted(seen)
    rig_ids = sorted(c.camera_id for c in rig.cameras)
    # the base that maps the most ids seen onto the rig's camera ids (ties: the lowest base)
    best: tuple[int, int] | None = None
    for s in ids:
        for c in rig_ids:
            for b in (s - 2 * c, s - 1 - 2 * c):
                if b < 0:
                    continue
                score = sum(1 for i in ids if i >= b and (i - b) // 2 in rig_ids)
                if best is None or score > best[0] or score == best[0] and b < best[1]:
                    best = (score, b)
    lo = min(ids)
    groups: dict[int, list[int]] = {}
    # grouped on the rig's base when every id is above it (k are then the camera_ids on the bus),
    # else on the base that fits
    base = rig.can.base_id if lo >= rig.can.base_id else (best[1] if best else lo - (lo % 2))
    for i in ids:
        if i >= base:
            groups.setdefault((i - base) // 2, []).append(i)
    ks = sorted(groups)
    shown = ", ".join(f"{base:#x}+2*{k}" for k in ks[:8]) + (", ..." if len(ks) > 8 else "")
    fits = []
    if best and best[0]:
        fits.append(f'"base_id": "{best[1]:#x}" (rig.json can.base_id, now {rig.can.base_id:#x}) '
                    f"maps {best[0]} of them onto the rig's camera_ids {rig_ids}")
    cams_as_is = sorted({(i - rig.can.base_id) // 2 for i in ids if i >= rig.can.base_id})
    if cams_as_is and len(cams_as_is) <= 64:
        fits.append(f"or, keeping base_id {rig.can.base_id:#x}, camera_ids {cams_as_is[:16]}"
                    + (" ..." if len(cams_as_is) > 16 else ""))
    return (f"{trailer.frames} frames arrived but no CAN id maps "
            f"to a camera of the rig (base_id {rig.can.base_id:#x}, camera_ids {rig_ids}): ids seen "
            f"{', '.join(f'{i:#x}' for i in ids[:12])}{' ...' if len(ids) > 12 else ''} "
            f"(as base + 2 k: {shown}); fix: {'; '.join(fits) or 'check the bus wiring and rig.json'}")
