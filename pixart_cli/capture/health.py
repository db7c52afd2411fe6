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


class HealthTracker:
    """Accumulates :class:`CameraHealth` for every camera id seen and every camera of the rig."""

    def __init__(self, rig: Rig | None) -> None:
        self.rig = rig
        rate = rig.sample_rate_hz if rig is not None else 100.0
        self.silence_s = SILENCE_PERIODS / rate
        self.cams: dict[int, _Cam] = {}

    def add(self, t_s: NDArray[np.float64], cam: NDArray[np.int64], slot: NDArray[np.int64],
            pts: NDArray[np.int64], absent_a: NDArray[np.bool_], absent_b: NDArray[np.bool_]) -> None:
        """One block of camera frames: times (N,) s, camera ids, first slots, (N, 4) points, masks."""
        if len(t_s) == 0:
            return
        # camera ids fit in 16 bits, where numpy's stable sort is a radix sort (linear time)
        order = np.argsort(cam.astype(np.int16), kind="stable")
        cs, t = cam[order], t_s[order]
        n = len(cs)
        starts = np.concatenate([[0], np.flatnonzero(np.diff(cs)) + 1])
        ends = np.concatenate([starts[1:], [n]])
        ids = cs[starts].tolist()
        aa, ab = absent_a[order], absent_b[order]
        p = pts[order]
        absent = np.add.reduceat(aa.astype(np.int64) + ab, starts).tolist()
        odd = np.add.reduceat((slot[order] == 2).astype(np.int64), starts).tolist()
        big, small = np.int64(1 << 30), np.int64(-1)
        lo = [np.minimum(np.minimum.reduceat(np.where(aa, big, p[:, k]), starts),
                         np.minimum.reduceat(np.where(ab, big, p[:, k + 2]), starts)).tolist() for k in (0, 1)]
        hi = [np.maximum(np.maximum.reduceat(np.where(aa, small, p[:, k]), starts),
                         np.maximum.reduceat(np.where(ab, small, p[:, k + 2]), starts)).tolist() for k in (0, 1)]
        gap = np.empty(n)
        gap[1:] = np.diff(t)
        gap[starts] = 0.0
        for j, c in enumerate(ids):
            st = self.cams.setdefault(int(c), _Cam())
            if st.last_s is not None:
                gap[starts[j]] = t[starts[j]] - st.last_s
            count = int(ends[j] - starts[j])
            st.frames += count
            st.absent += absent[j]
            st.points += 2 * count - absent[j]
            st.pairs[1] += odd[j]
            st.pairs[0] += count - odd[j]
            if st.first_s is None:
                st.first_s = float(t[starts[j]])
            st.last_s = float(t[ends[j] - 1])
            st.lo = [min(st.lo[0], lo[0][j]), min(st.lo[1], lo[1][j])]
            if hi[0][j] >= 0:
                st.hi = [max(st.hi[0], hi[0][j]), max(st.hi[1], hi[1][j])]
        for i in np.flatnonzero(gap > self.silence_s).tolist():
            st = self.cams[int(cs[i])]
            st.silent_count += 1
            if len(st.silent) < MAX_SILENT_LISTED:
                st.silent.append([float(t[i] - gap[i]), float(t[i])])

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
