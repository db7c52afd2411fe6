"""Per-camera health of a capture: counts, sample rate seen, silent periods, a stuck axis.

Memory is bounded: each camera keeps a few scalars and the first few silent periods, whatever the
length of the capture.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pixart_cli.models.capture import CameraHealth
from pixart_cli.models.rig import Rig

log = logging.getLogger(__name__)

SILENCE_PERIODS = 5.0
"""A gap between two frames of one camera longer than this many nominal sample periods is silent."""

MAX_SILENT_LISTED = 20
STUCK_MIN_POINTS = 20
"""A stuck axis is only reported once the camera gave at least this many present points."""


@dataclass
class _Cam:
    frames: int = 0
    points: int = 0
    absent: int = 0
    first_s: float | None = None
    last_s: float | None = None
    pairs: list[int] = field(default_factory=lambda: [0, 0])  # frames carrying slots 0/1, 2/3
    lo: list[int] = field(default_factory=lambda: [1 << 30, 1 << 30])  # min x, min y (present)
    hi: list[int] = field(default_factory=lambda: [-1, -1])
    silent: list[list[float]] = field(default_factory=list)
    silent_count: int = 0
    out_of_image: int = 0


class HealthTracker:
    """Accumulates :class:`CameraHealth` for every camera id seen and every camera of the rig."""

    def __init__(self, rig: Rig | None) -> None:
        self.rig = rig
        rate = rig.sample_rate_hz if rig is not None else 100.0
        self.silence_s = SILENCE_PERIODS / rate
        self.cams: dict[int, _Cam] = {}

    def add(self, t_s: NDArray[np.float64], cam: NDArray[np.int64], slot: NDArray[np.int64],
            pts: NDArray[np.int64], absent_a: NDArray[np.bool_], absent_b: NDArray[np.bool_]) -> None:
        """One block of camera frames: times (N,) s, camera ids (>= 0), first slots, (N, 4) points
        x_a y_a x_b y_b (0..65535), absent masks (N,) per slot pair."""
        n = len(t_s)
        if n == 0:
            return
        c = np.asarray(cam).astype(np.intp)
        size = int(c.max()) + 1
        every = np.bincount(c, minlength=size)
        present_ids = np.flatnonzero(every)
        ids = present_ids.tolist()
        counts = every[present_ids]
        aa, ab = np.asarray(absent_a, dtype=bool), np.asarray(absent_b, dtype=bool)
        # per camera sums and extremes straight from the frame order (bincount, ufunc.at): no gather
        absent = np.bincount(c, weights=aa.view(np.uint8) + ab.view(np.uint8), minlength=size)
        odd = np.bincount(c, weights=np.asarray(slot) == 2, minlength=size)
        # lowest and highest present x and y over both slots, branch-free: an absent slot's value
        # gets 2**30 added for the minimum and subtracted for the maximum (coordinates < 2**16)
        q = np.asarray(pts).astype(np.int32)
        fa = aa.view(np.uint8).astype(np.int32) << 30
        fb = ab.view(np.uint8).astype(np.int32) << 30
        lo_all = np.full((2, size), 1 << 30, dtype=np.int32)
        hi_all = np.full((2, size), -1, dtype=np.int32)
        for k in (0, 1):
            va, vb = q[:, k], q[:, k + 2]
            np.minimum.at(lo_all[k], c, np.minimum(va + fa, vb + fb))
            np.maximum.at(hi_all[k], c, np.maximum(va - fa, vb - fb))
        lo = lo_all[:, present_ids].T.tolist()
        hi = hi_all[:, present_ids].T.tolist()
        absent = absent[present_ids].astype(np.int64).tolist()
        odd = odd[present_ids].astype(np.int64).tolist()
        # frames of each camera in receive order (camera ids fit in 16 bits, where numpy's stable
        # sort is a radix sort): times for first / last frame and the gaps between frames
        order = np.argsort(c.astype(np.int16), kind="stable")
        ends = np.cumsum(counts)
        starts = ends - counts
        cs = np.repeat(present_ids, counts)
        counts = counts.tolist()
        t = np.asarray(t_s, dtype=np.float64)[order]
        gap = np.empty(n)
        np.subtract(t[1:], t[:-1], out=gap[1:])
        gap[starts] = 0.0
        for j, cid in enumerate(ids):
            st = self.cams.setdefault(int(cid), _Cam())
            if st.last_s is not None:
                gap[starts[j]] = t[starts[j]] - st.last_s
            count = counts[j]
            st.frames += count
            st.absent += absent[j]
            st.points += 2 * count - absent[j]
            st.pairs[1] += odd[j]
            st.pairs[0] += count - odd[j]
            if st.first_s is None:
                st.first_s = float(t[starts[j]])
            st.last_s = float(t[ends[j] - 1])
            st.lo = [min(st.lo[0], lo[j][0]), min(st.lo[1], lo[j][1])]
            if hi[j][0] >= 0:  # some slot was present
                st.hi = [max(st.hi[0], hi[j][0]), max(st.hi[1], hi[j][1])]
        for i in np.flatnonzero(gap > self.silence_s).tolist():
            st = self.cams[int(cs[i])]
            st.silent_count += 1
            if len(st.silent) < MAX_SILENT_LISTED:
                st.silent.append([float(t[i] - gap[i]), float(t[i])])

    def out_of_image(self, cam: NDArray[np.int64], n: NDArray[np.int64]) -> None:
        """Count ``n`` (N,) points outside the image for the frames of cameras ``cam`` (N,)."""
        per = np.bincount(np.asarray(cam).astype(np.intp), weights=n)
        for cid in np.flatnonzero(per).tolist():
            self.cams.setdefault(int(cid), _Cam()).out_of_image += int(per[cid])

    def report(self) -> list[CameraHealth]:
        """Health per camera, sorted by camera id: every camera seen and every rig camera."""
        by_id = self.rig.camera_by_id() if self.rig is not None else {}
        out: list[CameraHealth] = []
        for cid in sorted(set(self.cams) | set(by_id)):
            st = self.cams.get(cid)
            name = by_id[cid].name if cid in by_id else None
            in_rig = self.rig is None or cid in by_id
            if st is None:
                out.append(CameraHealth(camera_id=cid, name=name, in_rig=in_rig, seen=False))
                continue
            out.append(CameraHealth(
                camera_id=cid, name=name, frames=st.frames, points=st.points, absent_points=st.absent,
                rate_hz=_rate(st), silent_periods=st.silent, silent_count=st.silent_count,
                stuck_axis=_stuck(st), in_rig=in_rig, seen=True, first_s=st.first_s, last_s=st.last_s,
                out_of_image=st.out_of_image,
            ))
        return out


def _rate(st: _Cam) -> float | None:
    """Samples per second: frames of the busier slot pair over the time they span."""
    n = max(st.pairs)
    if n < 2 or st.first_s is None or st.last_s is None or st.last_s <= st.first_s:
        return None
    return round((n - 1) / (st.last_s - st.first_s), 3)


def _stuck(st: _Cam) -> str | None:
    """'x' or 'y' when that coordinate never changed while the other did."""
    if st.points < STUCK_MIN_POINTS:
        return None
    flat = [st.lo[i] == st.hi[i] for i in (0, 1)]
    if flat[0] and not flat[1]:
        return "x"
    if flat[1] and not flat[0]:
        return "y"
    return None
