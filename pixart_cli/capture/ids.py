"""A capture whose frames arrive but map to no camera of the rig, or to only some of them while
camera ids outside the rig speak: the ids seen, grouped as base + 2 k, and the ``base_id`` /
``camera_id`` values that would fit (capture exits 3). Also a rig whose image size does not fit the
points (most points of most cameras off the image)."""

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
        return partial_mismatch(trailer, rig)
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


#: a camera_id no rig camera has counts as a camera on the bus (not a stray or corrupted id) from
#: this many frames: half a second of one PixArt (100 Hz, 2 frames per sample)
MIN_FOREIGN_FRAMES = 100


#: an undecoded standard id counts as a camera's only below base_id + 2 * (the rig's highest
#: camera_id + this): a camera numbered a little past the rig's; a heartbeat (0x700 + node) or
#: any other device far above the camera ids is not one
FOREIGN_ID_WINDOW = 16


def foreign_pairs(unknown_ids: dict[str, int], base: int, max_camera_id: int) -> dict[int, int]:
    """camera_id -> frames of the undecoded standard ids that look like a camera no rig camera has:
    within the window above the rig's ids (:data:`FOREIGN_ID_WINDOW`), and both ids of the pair
    (a PixArt sends its x/y slots in two frames, base + 2 k and base + 2 k + 1)."""
    top = base + 2 * (max_camera_id + 1 + FOREIGN_ID_WINDOW)
    std = {int(key, 16): n for key, n in unknown_ids.items() if len(key) <= 3}
    out: dict[int, int] = {}
    for i, n in std.items():
        if base <= i < top and (i - base) % 2 == 0 and i + 1 in std:
            out[(i - base) // 2] = n + std[i + 1]
    return out


def partial_mismatch(trailer: CaptureTrailer, rig: Rig) -> str | None:
    """One line with the fix when some rig cameras sent no frame while camera ids that no rig
    camera has did (a camera_id written wrong, or numbered from 1); else None. A rig camera that is
    silent while no foreign camera speaks is a dead camera: capture only warns (filter names it)."""
    heard = {c.camera_id for c in trailer.cameras if c.seen and c.in_rig and c.frames}
    missing = [c for c in rig.cameras if c.camera_id not in heard]
    foreign: dict[int, int] = {}
    for c in trailer.cameras:
        if c.seen and not c.in_rig and c.frames:
            foreign[c.camera_id] = foreign.get(c.camera_id, 0) + c.frames
    base = rig.can.base_id
    for k, n in foreign_pairs(trailer.unknown_ids, base, max(c.camera_id for c in rig.cameras)).items():
        foreign[k] = foreign.get(k, 0) + n
    if not missing or not foreign:
        return None
    # a camera speaks much: ignore stray ids (a few frames) beside the rig's own rates
    typical = max(c.frames for c in trailer.cameras if c.seen and c.in_rig and c.frames)
    loud = sorted(k for k, n in foreign.items() if n >= max(0.1 * typical, MIN_FOREIGN_FRAMES))
    if not loud:
        return None
    names = ", ".join(f"{c.name} (camera_id {c.camera_id})" for c in missing)
    ids = ", ".join(f"{k} (CAN ids {base + 2 * k:#x}, {base + 2 * k + 1:#x}: {foreign[k]} frames)"
                    for k in loud[:8])
    bus = sorted(heard | set(loud))
    rig_ids = sorted(c.camera_id for c in rig.cameras)
    shift = [d for d in range(-len(bus), len(bus) + 1)
             if d and len(bus) == len(rig_ids) and [i + d for i in rig_ids] == bus]
    if shift:   # every camera_id off by the same amount (numbered from 1 instead of 0)
        verb = f"subtract {-shift[0]} from" if shift[0] < 0 else f"add {shift[0]} to"
        fix = f"the bus has camera_ids {bus}: {verb} every camera_id (numbered from 1 instead of 0?)"
    elif len(missing) == len(loud):
        fix = "set " + ", ".join(f"{c.name} camera_id {k}" for c, k in zip(missing, loud, strict=True))
        fix += " (in this order if the wiring follows it)" if len(loud) > 1 else ""
    else:
        fix = f"give the rig's cameras the camera_ids on the bus ({bus})"
    return (f"{len(missing)} camera(s) of the rig sent no frame: {names}, while camera_id(s) that "
            f"no rig camera has did: {ids}; camera_id in rig.json wrong? fix: {fix}")


#: a rig's image size is wrong when more than this fraction of the points of most cameras is off it
MAX_OFF_IMAGE_FRACTION = 0.5


def image_mismatch(trailer: CaptureTrailer, rig: Rig | None) -> str | None:
    """One line with the fix when most points of most rig cameras fall off the rig's image (an
    image size written wrong, e.g. 128 x 96 for a 1024 x 768 sensor); else None. One camera off
    its image is a fault of that camera: counted in the trailer, not an error."""
    if rig is None:
        return None
    cams = [c for c in trailer.cameras if c.in_rig and c.seen and c.points + c.out_of_image > 0]
    off = [c for c in cams if c.out_of_image > MAX_OFF_IMAGE_FRACTION * (c.points + c.out_of_image)]
    if not cams or 2 * len(off) <= len(cams):
        return None
    n_off = sum(c.out_of_image for c in off)
    n_all = sum(c.points + c.out_of_image for c in off)
    w, h = rig.image.width, rig.image.height
    return (f"{len(off)} of {len(cams)} cameras have most points off the rig's {w} x {h} image "
            f"({n_off} of {n_all} points; {', '.join(c.name or str(c.camera_id) for c in off[:6])}"
            f"{' ...' if len(off) > 6 else ''}): rig.json image.width / image.height wrong? fix: "
            "write the sensor's resolution (1024 x 768 by default)")
