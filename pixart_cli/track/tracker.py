"""Association, identification and fusion of LED sightings into robot tracks.

One call of :meth:`Tracker.sample` handles one camera sample (up to 4 blobs, already on the LED
plane of the robots, reference frame). In order:

1. every live track is predicted to the sample time and each blob is given to the (track, LED) it
   fits best: greedy in Mahalanobis distance, gated at ``GATE_CHI2`` and at ``GATE_M``, one blob per
   LED and one LED per blob. A blob no track claims and that stays on the same pixel for
   ``STATIC_S`` is a static (sunlight) blob and is ignored from then on; a single-sample jump lands
   inside a track's gate only by accident and is otherwise simply left over;
2. each track with sightings is updated (``RobotFilter.update_leds``; sightings of a second camera
   are fused by the same filter, each with its own sigma). Without an outer LED the heading comes
   from the motion (``RobotFilter.motion_heading``);
3. left-over blobs whose spacings match a robot's LED offsets (all its LEDs lit at once, within
   ``INIT_TOL_M``) start a new, unnamed track away from existing ones;
4. every track notes, per LED, lit / dark / unknown (dark only where the LED's predicted pixel is in
   the image, the sample is complete and had a free slot); a track is named when exactly one robot
   not held by another track has a blink code consistent with those notes at some phase, over at
   least one blink cycle. A named track keeps its name while its notes stay consistent with it, so
   two robots with different patterns never swap names;
5. a named track yields a pose line when its lead camera (the first camera still seeing it) samples
   it; the line lists every camera fused since the previous line.

Tracks not measured for ``LOST_S`` are dropped (the robot left every footprint).
"""

from __future__ import annotations

import itertools
import logging
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pixart_cli.models.rig import Robot
from pixart_cli.track.filter import RobotFilter, wrap

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

GATE_CHI2 = 25.0
GATE_M = 0.04
STATIC_S = 2.0
STATIC_PX = 2.5
STATIC_GONE_S = 1.0
INIT_TOL_M = 0.012
INIT_CLEAR_M = 0.25
LOST_S = 0.5
LEAD_HOLD_S = 0.03
PHASE_STEP_S = 0.005
MISMATCH_FRAC = 0.05
WITHDRAW_FRAC = 0.2
"""A name is given when at most MISMATCH_FRAC of the notes contradict the code (at the best phase),
and withdrawn when more than WITHDRAW_FRAC do (host time stamps jitter under load)."""
VERIFY_EVERY = 100
IDENTIFY_EVERY = 5
MAX_NOTES = 400
"""An unnamed track tries its name every IDENTIFY_EVERY updates (a try costs ~1 ms per robot)."""
HISTORY_CYCLES = 3
LOST_HEADING_RAD = 0.05
RING_TOL_M = 0.012


@dataclass(slots=True)
class Blob:
    """One point of a camera sample: slot, pixel and its plane position per robot height."""

    slot: int
    uv: tuple[float, float]
    xy: dict[float, Array]  # height -> (2,) plane position, m
    sigma_m: dict[float, float]  # height -> isotropic plane sigma, m (noise)
    gate_m: float = 0.0  # the camera's calibration uncertainty on the plane, m (gating only)


@dataclass(slots=True)
class Sample:
    """One camera sample: ``cam`` index, time, blobs; ``complete`` when both frames arrived."""

    cam: int
    t: float
    blobs: list[Blob]
    complete: bool


@dataclass
class Track:
    """One robot being followed."""

    tid: int
    robot: int | None  # index into the robots, None until identified
    shape: int  # index of the LED layout (robots sharing offsets share a shape)
    f: RobotFilter
    t_seen: float
    lead: int | None = None
    lead_t: float = -math.inf
    pending_cams: set[int] = field(default_factory=set)
    pending_leds: int = 0
    notes: deque[tuple[float, int, bool]] = field(default_factory=deque)  # (t, led, lit)
    updates: int = 0
    t_first: float = 0.0
    tentative: bool = False  # one of two readings of a two-LED start (see _start_pairs)
    twin: Track | None = None


@dataclass
class Pose:
    """A pose line before serialisation."""

    t_s: float
    robot: str
    x_m: float
    y_m: float
    theta_rad: float
    sigma_xy_mm: float
    sigma_theta_rad: float
    cameras: list[str]
    leds: int

    def as_dict(self) -> dict[str, Any]:
        return {"t_s": round(self.t_s, 6), "robot": self.robot, "x_m": round(self.x_m, 5),
                "y_m": round(self.y_m, 5), "theta_rad": round(self.theta_rad, 5),
                "sigma_xy_mm": round(self.sigma_xy_mm, 3), "sigma_theta_rad": round(self.sigma_theta_rad, 5),
                "cameras": self.cameras, "leds": self.leds}


class Projector:
    """Predicted pixels of plane points in one camera (for the dark/unknown decision)."""

    def __init__(self, model: Any, values: Array, T_ref_cam: Array, width: int, height: int) -> None:
        self.model, self.values = model, values
        self.R, self.c = T_ref_cam[:3, :3], T_ref_cam[:3, 3]
        self.width, self.height = width, height

    def inside(self, X: Array, margin: float = 8.0) -> NDArray[np.bool_]:
        Xc = (X - self.c) @ self.R
        uv, ok = self.model.project(self.values, Xc)
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        ok = np.asarray(ok, dtype=bool).reshape(-1) & (Xc[:, 2] > 0)
        return ok & (uv[:, 0] >= margin) & (uv[:, 0] <= self.width - 1 - margin) & \
            (uv[:, 1] >= margin) & (uv[:, 1] <= self.height - 1 - margin)


class Tracker:
    """Robot tracks from camera samples (see the module doc)."""

    def __init__(self, robots: list[Robot], camera_names: list[str], projectors: list[Projector]) -> None:
        self.robots = robots
        self.names = camera_names
        self.proj = projectors
        shapes: list[tuple[float, ...]] = []
        self.shape_of: list[int] = []
        for r in robots:
            key = tuple(r.led_offsets_m) + (r.height_m,)
            if key not in shapes:
                shapes.append(key)
            self.shape_of.append(shapes.index(key))
        self.shapes = [np.array(s[:-1]) for s in shapes]
        self.shape_height = [s[-1] for s in shapes]
        self.heights = sorted({r.height_m for r in robots})
        self.reach = [float(np.abs(o).max()) for o in self.shapes]
        self.span_s = HISTORY_CYCLES * max(r.blink.slot_s * r.blink.cycle for r in robots)
        self.patterns = [np.array(r.blink.states(), dtype=bool) for r in robots]  # (L, n)
        self.tracks: list[Track] = []
        self.static: list[list[list[float]]] = [[] for _ in camera_names]  # per cam: [u, v, t0, t1]
        self.static_fixed: list[list[list[float]]] = [[] for _ in camera_names]  # [u, v, t_last]
        self._next_id = 0
        self._t_drop = -math.inf
        self.counts = {"tracks_started": 0, "tracks_dropped": 0, "named": 0, "unnamed": 0,
                       "static_blobs": 0, "blobs_unused": 0}

    # -- public -----------------------------------------------------------------------------

    def sample(self, s: Sample) -> list[Pose]:
        """Handle one camera sample; returns the pose lines it completes."""
        if s.t - self._t_drop > 0.05:
            self._drop_lost(s.t)
            self._t_drop = s.t
        blobs = [b for b in s.blobs if not self._is_static(s.cam, b, s.t)]
        near = self._near(s, blobs)
        preds = [(tr, *tr.f.predicted(s.t)) for tr in near]
        firm = [i for i, (tr, _, _) in enumerate(preds) if not tr.tentative]
        pairs = self._associate(blobs, preds, firm, set())
        used = {bi for bi, _, _ in pairs}
        for i in firm:
            tr, sp, P = preds[i]
            if P[2, 2] > LOST_HEADING_RAD ** 2:
                have = {led for _, ti, led in pairs if ti == i}
                for bi, _, led in self._ring(tr, blobs, used, sp, P):
                    if led not in have:
                        pairs.append((bi, i, led))
                        used.add(bi)
                        have.add(led)
        taken = set(used)
        for i, (tr, _, _) in enumerate(preds):  # each reading of a two-LED start on what is left
            if tr.tentative:
                extra = self._associate(blobs, preds, [i], taken)
                pairs += extra
                used |= {bi for bi, _, _ in extra}
        by_track: dict[int, list[tuple[int, int]]] = {}
        for bi, ti, led in pairs:
            by_track.setdefault(ti, []).append((bi, led))
        out: list[Pose] = []
        for ti, (tr, sp, sP) in enumerate(preds):
            got = by_track.get(ti, [])
            if not got:
                continue
            self._note(tr, s, sp, {led for _, led in got}, len(s.blobs))
            offs = self.shapes[tr.shape]
            h = self.shape_height[tr.shape]
            if s.t > tr.f.t:
                tr.f.take(s.t, sp, sP)
            if tr.f.P[2, 2] > LOST_HEADING_RAD ** 2:
                self._regain_heading(tr, got, blobs, offs, h)
            tr.f.update_leds(offs[[led for _, led in got]], np.array([blobs[bi].xy[h] for bi, _ in got]),
                             np.array([blobs[bi].sigma_m[h] for bi, _ in got]))
            outer = [led for _, led in got if abs(offs[led]) > 1e-9]
            if not outer:
                heading = tr.f.motion_heading()
                if heading is not None:
                    tr.f.update_heading(heading, tr.f.motion_heading_sigma())
            tr.t_seen = s.t
            tr.updates += 1
            tr.pending_cams.add(s.cam)
            tr.pending_leds += len(got)
            if tr.updates % (IDENTIFY_EVERY if tr.robot is None else VERIFY_EVERY) == 0:
                self._identify(tr)
            if tr.lead is None or tr.lead == s.cam or s.t - tr.lead_t > LEAD_HOLD_S:
                tr.lead = s.cam
            if tr.lead == s.cam:
                tr.lead_t = s.t
                if tr.robot is not None:
                    out.append(self._pose(tr, s.t))
        left = [b for i, b in enumerate(blobs) if i not in used]
        if left:
            left = self._start_tracks(s, left)
        if len(left) >= 2:
            left = self._start_pairs(s, left)
        self._static_candidates(s, left)
        return out

    # -- association --------------------------------------------------------------------------

    def _near(self, s: Sample, blobs: list[Blob]) -> list[Track]:
        """Tracks that could own one of the blobs (cheap position-only prediction)."""
        if not blobs:
            return []
        out = []
        for tr in self.tracks:
            h = self.shape_height[tr.shape]
            dt = max(s.t - tr.f.t, 0.0)
            x = tr.f.s[0] + tr.f.s[3] * dt
            y = tr.f.s[1] + tr.f.s[4] * dt
            reach = self.reach[tr.shape] + 0.1 + 1.0 * dt
            for b in blobs:
                z = b.xy.get(h)
                if z is not None and abs(z[0] - x) < reach and abs(z[1] - y) < reach:
                    out.append(tr)
                    break
        return out

    def _associate(self, blobs: list[Blob], preds: list[tuple[Track, Array, Array]], which: list[int],
                   taken: set[int]) -> list[tuple[int, int, int]]:
        cand: list[tuple[float, int, int, int]] = []
        for ti in which:
            tr, sp, P = preds[ti]
            offs = self.shapes[tr.shape]
            h = self.shape_height[tr.shape]
            leds = RobotFilter.led_positions(sp, offs).tolist()
            for bi, b in enumerate(blobs):
                if bi in taken:
                    continue
                z = b.xy.get(h)
                if z is None:
                    continue
                zx, zy = float(z[0]), float(z[1])
                for led, (lx, ly) in enumerate(leds):
                    if abs(lx - zx) > GATE_M or abs(ly - zy) > GATE_M or math.hypot(lx - zx, ly - zy) > GATE_M:
                        continue
                    m2 = tr.f.mahalanobis2(float(offs[led]), z, math.hypot(b.sigma_m[h], b.gate_m), sp, P)
                    if m2 < GATE_CHI2:
                        cand.append((m2, bi, ti, led))
        cand.sort()
        taken_b: set[int] = set()
        taken_l: set[tuple[int, int]] = set()
        out = []
        for _, bi, ti, led in cand:
            if bi in taken_b or (ti, led) in taken_l:
                continue
            taken_b.add(bi)
            taken_l.add((ti, led))
            out.append((bi, ti, led))
        return out

    def _ring(self, tr: Track, blobs: list[Blob], taken: set[int], sp: Array, P: Array
              ) -> list[tuple[int, int, int]]:
        """While the heading is lost: outer LEDs found at their distance from the robot's position,
        in any direction (no other robot's LED is that close)."""
        offs = self.shapes[tr.shape]
        h = self.shape_height[tr.shape]
        tol = RING_TOL_M + 3.0 * math.sqrt(max(P[0, 0] + P[1, 1], 0.0))
        out: list[tuple[float, int, int]] = []
        for bi, b in enumerate(blobs):
            z = b.xy.get(h)
            if bi in taken or z is None:
                continue
            r = float(np.linalg.norm(z - sp[:2]))
            for led, o in enumerate(offs.tolist()):
                if abs(o) > 1e-9 and abs(r - abs(o)) < tol:
                    out.append((abs(r - abs(o)), bi, led))
        out.sort()
        seen_b: set[int] = set()
        seen_l: set[int] = set()
        res = []
        for _, bi, led in out:
            if bi not in seen_b and led not in seen_l:
                seen_b.add(bi)
                seen_l.add(led)
                res.append((bi, -1, led))
        return res

    def _regain_heading(self, tr: Track, got: list[tuple[int, int]], blobs: list[Blob], offs: Array,
                        h: float) -> None:
        """Reset a lost heading from the first outer LED sighting (relative to the middle one when
        it was seen, else to the estimated position)."""
        outer = [(bi, led) for bi, led in got if abs(offs[led]) > 1e-9]
        if not outer:
            return
        zero = [bi for bi, led in got if abs(offs[led]) <= 1e-9]
        ref = blobs[zero[0]].xy[h] if zero else tr.f.s[:2]
        bi, led = outer[0]
        d = (blobs[bi].xy[h] - ref) * (1.0 if offs[led] > 0 else -1.0)
        tr.f.reset_heading(math.atan2(d[1], d[0]), 0.05)

    # -- new tracks ---------------------------------------------------------------------------

    def _start_tracks(self, s: Sample, left: list[Blob]) -> list[Blob]:
        for shape, offs in enumerate(self.shapes):
            h = self.shape_height[shape]
            L = len(offs)
            if len(left) < L:
                continue
            pts = [b.xy.get(h) for b in left]
            done = False
            for combo in itertools.permutations(range(len(left)), L):
                if any(pts[i] is None for i in combo):
                    continue
                P = np.array([pts[i] for i in combo])
                ok = all(abs(np.linalg.norm(P[a] - P[b]) - abs(offs[a] - offs[b])) < INIT_TOL_M
                         for a in range(L) for b in range(a + 1, L))
                if not ok:
                    continue
                # pose: heading from the first to the last LED by offset, position by least squares
                order = np.argsort(offs)
                d = P[order[-1]] - P[order[0]]
                theta = math.atan2(d[1], d[0])
                u = np.array([math.cos(theta), math.sin(theta)])
                xy = (P - offs[:, None] * u[None, :]).mean(axis=0)
                if any(np.linalg.norm(tr.f.s[:2] - xy) < INIT_CLEAR_M for tr in self.tracks):
                    continue
                tr = Track(tid=self._next_id, robot=None, shape=shape, f=RobotFilter(
                    s.t, float(xy[0]), float(xy[1]), theta, 0.005, 0.1), t_seen=s.t, t_first=s.t)
                self._next_id += 1
                self.tracks.append(tr)
                self.counts["tracks_started"] += 1
                log.debug("track %d started at (%.3f, %.3f) by camera %s", tr.tid, xy[0], xy[1],
                          self.names[s.cam])
                for led in range(L):
                    tr.notes.append((s.t, led, True))
                left = [b for j, b in enumerate(left) if j not in combo]
                done = True
                break
            if done and len(left) >= L:
                return self._start_tracks(s, left)
        return left

    def _start_pairs(self, s: Sample, left: list[Blob]) -> list[Blob]:
        """Two left-over blobs whose distance matches one pair of a robot's LEDs start two tentative
        tracks, one per reading (which blob is which LED); the blink codes keep the right one (the
        other soon contradicts every robot: e.g. its always-on LED goes dark) and drop its twin."""
        for shape, offs in enumerate(self.shapes):
            h = self.shape_height[shape]
            L = len(offs)
            for i, j in itertools.combinations(range(len(left)), 2):
                a, b = left[i].xy.get(h), left[j].xy.get(h)
                if a is None or b is None:
                    continue
                dist = float(np.linalg.norm(b - a))
                match = [(p, q) for p in range(L) for q in range(L)
                         if p < q and abs(dist - abs(offs[q] - offs[p])) < INIT_TOL_M]
                if len(match) != 1:
                    continue
                p, q = match[0]
                made = []
                for za, zb in ((a, b), (b, a)):  # za is LED p, zb LED q
                    d = (zb - za) * (1.0 if offs[q] > offs[p] else -1.0)
                    theta = math.atan2(d[1], d[0])
                    u = np.array([math.cos(theta), math.sin(theta)])
                    xy = ((za - offs[p] * u) + (zb - offs[q] * u)) / 2
                    if any(np.linalg.norm(tr.f.s[:2] - xy) < INIT_CLEAR_M for tr in self.tracks):
                        continue
                    tr = Track(tid=self._next_id, robot=None, shape=shape, f=RobotFilter(
                        s.t, float(xy[0]), float(xy[1]), theta, 0.005, 0.1), t_seen=s.t, t_first=s.t,
                        tentative=True)
                    tr.notes.extend([(s.t, p, True), (s.t, q, True)])
                    self._next_id += 1
                    made.append(tr)
                if not made:
                    continue
                if len(made) == 2:
                    made[0].twin, made[1].twin = made[1], made[0]
                self.tracks.extend(made)
                self.counts["tracks_started"] += len(made)
                log.debug("tentative tracks %s started by camera %s", [t.tid for t in made], self.names[s.cam])
                rest = [bl for k, bl in enumerate(left) if k not in (i, j)]
                return self._start_pairs(s, rest) if len(rest) >= 2 else rest
        return left

    def _drop_lost(self, t: float) -> None:
        keep = []
        for tr in self.tracks:
            if t - tr.t_seen > LOST_S:
                self.counts["tracks_dropped"] += 1
                log.debug("track %d (%s) lost", tr.tid, self._name(tr))
            else:
                keep.append(tr)
        self.tracks = keep

    # -- static blobs -------------------------------------------------------------------------

    def _is_static(self, cam: int, b: Blob, t: float) -> bool:
        """True for a blob on a known static blob's pixel; a static blob not seen for STATIC_GONE_S
        is forgotten (it was a robot standing still before its track started, or the sun moved)."""
        fixed = self.static_fixed[cam]
        if not fixed:
            return False
        hit = False
        for c in fixed:
            if abs(b.uv[0] - c[0]) <= STATIC_PX and abs(b.uv[1] - c[1]) <= STATIC_PX:
                c[2] = t
                hit = True
        self.static_fixed[cam] = [c for c in fixed if t - c[2] < STATIC_GONE_S]
        return hit

    def _static_candidates(self, s: Sample, left: list[Blob]) -> None:
        cands = self.static[s.cam]
        for b in left:
            for c in cands:
                if abs(b.uv[0] - c[0]) <= STATIC_PX and abs(b.uv[1] - c[1]) <= STATIC_PX:
                    c[3] = s.t
                    if s.t - c[2] > STATIC_S:
                        self.static_fixed[s.cam].append([c[0], c[1], s.t])
                        self.counts["static_blobs"] += 1
                        log.info("camera %s: static blob at (%.0f, %.0f) px ignored (sunlight?)",
                                 self.names[s.cam], c[0], c[1])
                        c[2] = math.inf
                    break
            else:
                cands.append([b.uv[0], b.uv[1], s.t, s.t])
        self.static[s.cam] = [c for c in cands if s.t - c[3] < 0.3 and math.isfinite(c[2])]

    # -- identity -----------------------------------------------------------------------------

    def _note(self, tr: Track, s: Sample, sp: Array, seen: set[int], n_blobs: int) -> None:
        offs = self.shapes[tr.shape]
        # dark only where the LED surely is: a complete sample with a free slot and a known heading
        # (a named track notes dark LEDs on every 4th update only: enough to check its name, and
        # the projection into the camera is the costliest step of a sample)
        dark_ok = s.complete and n_blobs < 4 and tr.f.P[2, 2] < LOST_HEADING_RAD ** 2 and \
            (tr.robot is None or tr.updates % 4 == 0)
        missing = [led for led in range(len(offs)) if led not in seen]
        if missing and dark_ok and seen:
            h = self.shape_height[tr.shape]
            X = np.zeros((len(missing), 3))
            X[:, :2] = RobotFilter.led_positions(sp, offs[missing])
            X[:, 2] = h
            inside = self.proj[s.cam].inside(X)
            for led, ins in zip(missing, inside.tolist(), strict=True):
                if ins:
                    tr.notes.append((s.t, led, False))
        for led in seen:
            tr.notes.append((s.t, led, True))
        while tr.notes and tr.notes[0][0] < s.t - self.span_s:
            tr.notes.popleft()

    def _cycle_s(self, r: int) -> float:
        return self.robots[r].blink.slot_s * self.robots[r].blink.cycle

    def _consistent(self, tr: Track, r: int, frac: float = MISMATCH_FRAC) -> bool | None:
        """Whether robot ``r``'s code fits the track's notes at some phase (None: too few notes)."""
        if self.shape_of[r] != tr.shape or not tr.notes:
            return False
        skip = max(len(tr.notes) - MAX_NOTES, 0)  # the newest MAX_NOTES are plenty
        notes = np.array(list(itertools.islice(tr.notes, skip, None)), dtype=float)
        t, led, lit = notes[:, 0], notes[:, 1].astype(int), notes[:, 2] > 0.5
        cyc = self._cycle_s(r)
        if len(t) < 10:
            return None
        pat = self.patterns[r]
        slot = self.robots[r].blink.slot_s
        phases = np.arange(0.0, cyc, PHASE_STEP_S)
        k = np.floor((t[None, :] + phases[:, None]) / slot).astype(np.int64) % pat.shape[1]
        pred = pat[led[None, :], k]
        miss = (pred != lit[None, :]).sum(axis=1)
        return bool(miss.min() <= max(2, frac * len(t)))

    def _identify(self, tr: Track) -> None:
        held = {o.robot for o in self.tracks if o is not tr and o.robot is not None and not o.tentative}
        if tr.robot is not None:
            if self._consistent(tr, tr.robot, WITHDRAW_FRAC) is False:
                log.warning("track %d: blinks no longer match %s; name withdrawn", tr.tid, self._name(tr))
                self.counts["unnamed"] += 1
                tr.robot = None
            return
        fits = []
        for r in range(len(self.robots)):
            if r in held:
                continue
            ok = self._consistent(tr, r)
            if ok is None:
                return
            if ok:
                fits.append(r)
        if not fits and tr.tentative and len(tr.notes) >= 20:  # a reading no robot's code fits
            self._remove(tr)
            return
        if tr.tentative and (tr.twin is not None or tr.notes[-1][0] - tr.notes[0][0] < max(
                self._cycle_s(r) for r in fits or [0])):
            return  # a reading is named only once its twin is gone, after a whole blink cycle
        if len(fits) == 1:
            tr.robot = fits[0]
            self.counts["named"] += 1
            log.debug("track %d is %s", tr.tid, self._name(tr))
            if tr.tentative:
                tr.tentative = False
                if tr.twin is not None:
                    self._remove(tr.twin)
                    tr.twin = None
            # a tentative reading of the same robot elsewhere is now wrong
            for o in list(self.tracks):
                if o is not tr and o.tentative and o.robot == tr.robot:
                    self._remove(o)

    def _remove(self, tr: Track) -> None:
        if tr in self.tracks:
            self.tracks.remove(tr)
            log.debug("track %d dropped (its reading fits no robot)", tr.tid)
        if tr.twin is not None:
            tr.twin.twin = None
            tr.twin = None

    def _name(self, tr: Track) -> str:
        return self.robots[tr.robot].name if tr.robot is not None else f"track{tr.tid}"

    # -- output -------------------------------------------------------------------------------

    def _pose(self, tr: Track, t: float) -> Pose:
        s, P = tr.f.s, tr.f.P
        cams = sorted(tr.pending_cams)
        pose = Pose(t_s=t, robot=self._name(tr), x_m=float(s[0]), y_m=float(s[1]),
                    theta_rad=wrap(float(s[2])), sigma_xy_mm=1000.0 * math.sqrt(max((P[0, 0] + P[1, 1]) / 2, 0.0)),
                    sigma_theta_rad=math.sqrt(max(P[2, 2], 0.0)),
                    cameras=[self.names[c] for c in cams], leds=tr.pending_leds)
        tr.pending_cams = set()
        tr.pending_leds = 0
        return pose
