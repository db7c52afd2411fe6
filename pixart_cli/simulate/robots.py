"""Simulated robots: smooth random drives over the floor, blinking LEDs, and their blobs in the cameras.

Each robot is a unicycle (forward speed up to ``MAX_SPEED_M_S``, turning in place too) driven by
random piecewise-constant commands that are followed with bounded accelerations, so paths are
smooth. A robot keeps inside the floor area (the cameras' footprint plus a margin) and away from the
others (``CLEARANCE_M`` between centres) by turning in place when it would leave or come too close.
Its LEDs sit on its +x axis (``Robot.led_offsets_m``) at ``Robot.height_m`` with their axis
vertical, and blink their codes on the robot's own clock (a random phase).

Random numbers come from their own streams, ``SeedSequence([seed, ROBOT_STREAM])`` for the paths
and ``[seed, ROBOT_STREAM, block, camera]`` for detection and pixel noise, so adding robots changes
neither the cameras nor the board data of a seed, and the cameras do not depend on the robots.

In a camera a blob keeps its slot while it stays visible (the PixArt's behaviour); a new blob takes
the lowest free slot; blobs beyond the 4 slots are not reported. Slots already used by the sun blob
or a calibration LED are not taken.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pixart_cli.errors import UsageError
from pixart_cli.models.rig import Robot, RobotBlink
from pixart_cli.protocol import ABSENT, SLOTS

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

ROBOT_STREAM = 0x7B07
TRUTH_RATE_HZ = 100.0
MAX_SPEED_M_S = 0.5
MAX_TURN_RAD_S = 1.5
ACCEL_M_S2 = 0.6
ANG_ACCEL_RAD_S2 = 4.0
CLEARANCE_M = 0.55
FLOOR_MARGIN_M = 0.3

DEFAULT_OFFSETS_M = [-0.06, 0.0, 0.09]
"""Back, middle, front LED along the robot's +x axis (the lab's Turtlebots: unequal spacings)."""

_DUTIES = [(6, 6), (5, 7), (7, 5), (4, 6), (6, 4), (5, 5), (4, 4), (3, 6)]
"""(back, front) lit slots of 8 per default pattern: distinct pairs tell robots apart whatever the
phase, and every pattern has slots with both outer LEDs dark (heading from motion then)."""


def default_robots(n: int) -> list[Robot]:
    """``n`` Turtlebot-like robots tb1..tbN: LEDs at -0.06, 0, +0.09 m, 0.45 m up, middle always on,
    the outer LEDs blinking distinct 8-slot codes of 0.05 s."""
    if n > len(_DUTIES):
        raise UsageError(f"simulate: robots = {n}: at most {len(_DUTIES)} default blink patterns; "
                         "describe more robots in the rig's robots")
    out = []
    for i in range(n):
        back, front = _DUTIES[i]
        codes = ["1" * back + "0" * (8 - back), "1", "1" * front + "0" * (8 - front)]
        out.append(Robot(name=f"tb{i + 1}", led_offsets_m=list(DEFAULT_OFFSETS_M), height_m=0.45,
                         blink=RobotBlink(slot_s=0.05, codes=codes)))
    return out


@dataclass
class SimRobot:
    """One robot of a scene: its description, blink phase and true path at TRUTH_RATE_HZ."""

    robot: Robot
    phase_s: float  # blink clock offset: slot index = floor((t + phase_s) / slot_s)
    t_s: Array  # (K,) s after t0
    xy: Array  # (K, 2) m, reference frame
    theta: Array  # (K,) rad, unwrapped

    def pose_at(self, t: Array) -> tuple[Array, Array]:
        """Interpolated (N, 2) position and (N,) heading at times ``t`` (s after t0)."""
        x = np.interp(t, self.t_s, self.xy[:, 0])
        y = np.interp(t, self.t_s, self.xy[:, 1])
        return np.stack([x, y], axis=1), np.interp(t, self.t_s, self.theta)

    def lit(self, t: Array) -> NDArray[np.bool_]:
        """(N, L) lit state of each LED at times ``t``."""
        blink = self.robot.blink
        states = np.array(blink.states(), dtype=bool)  # (L, n)
        k = np.floor((t + self.phase_s) / blink.slot_s).astype(np.int64) % blink.cycle
        return states[:, k].T


@dataclass
class RobotSlots:
    """Per camera index, the blob key (robot * 8 + LED) held by each slot (-1: free); per robot, the
    sample times (s after t0) at which some camera reported one of its outer LEDs."""

    held: dict[int, list[int]] = field(default_factory=dict)
    outer_t: dict[int, list[float]] = field(default_factory=dict)

    def outer_intervals(self, r: int, t0: float, gap_s: float = 0.015) -> list[list[float]]:
        """Runs of ``outer_t[r]`` (gaps up to ``gap_s``) as [start, end] Unix s."""
        t = np.sort(np.asarray(self.outer_t.get(r, []), dtype=float))
        if not t.size:
            return []
        cut = np.flatnonzero(np.diff(t) > gap_s)
        starts = np.r_[t[0], t[cut + 1]]
        ends = np.r_[t[cut], t[-1]]
        return [[round(t0 + a, 6), round(t0 + b, 6)] for a, b in zip(starts, ends, strict=True)]


def drive(robots: list[Robot], t_end_s: float, lo: Array, hi: Array, seed: int) -> list[SimRobot]:
    """Random smooth paths for ``robots`` over the floor ``[lo, hi]`` (x, y) for ``t_end_s`` s."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, ROBOT_STREAM]))
    n = len(robots)
    dt = 1.0 / TRUTH_RATE_HZ
    K = int(math.ceil(t_end_s * TRUTH_RATE_HZ)) + 2
    size = hi - lo
    if n and (size < 0.4).any():
        raise UsageError("simulate: the floor under the cameras is too small to drive robots")
    # start positions: spread out (rejection sampling), random headings
    pos = np.zeros((n, 2))
    for i in range(n):
        for _ in range(1000):
            p = rng.uniform(lo + 0.2, hi - 0.2)
            if all(np.linalg.norm(p - pos[j]) > CLEARANCE_M * 1.2 for j in range(i)):
                break
        pos[i] = p
    theta = rng.uniform(-math.pi, math.pi, n)
    phases = rng.uniform(0.0, 10.0, n)
    v = np.zeros(n)
    w = np.zeros(n)
    cmd_v = np.zeros(n)
    cmd_w = np.zeros(n)
    cmd_until = np.zeros(n)
    centre = (lo + hi) / 2
    xs = np.zeros((K, n, 2))
    th = np.zeros((K, n))
    dv, dw = ACCEL_M_S2 * dt, ANG_ACCEL_RAD_S2 * dt
    for k in range(K):
        t = k * dt
        xs[k], th[k] = pos, theta
        for i in range(n):
            if t >= cmd_until[i]:  # a new random command
                kind = rng.random()
                if kind < 0.25:  # turn in place
                    cmd_v[i], cmd_w[i] = 0.0, rng.choice([-1.0, 1.0]) * rng.uniform(0.4, MAX_TURN_RAD_S)
                elif kind < 0.3:  # stand still
                    cmd_v[i], cmd_w[i] = 0.0, 0.0
                else:  # drive a curve
                    cmd_v[i], cmd_w[i] = rng.uniform(0.1, MAX_SPEED_M_S), rng.uniform(-0.8, 0.8)
                cmd_until[i] = t + rng.uniform(0.8, 4.0)
            # keep inside the floor and away from the others: turn in place toward safety
            px_i, py_i = float(pos[i, 0]), float(pos[i, 1])
            ax = px_i + 0.35 * math.cos(theta[i])
            ay = py_i + 0.35 * math.sin(theta[i])
            unsafe = not (lo[0] <= ax <= hi[0] and lo[1] <= ay <= hi[1])
            for j in range(n):
                if j != i and math.hypot(ax - pos[j, 0], ay - pos[j, 1]) < CLEARANCE_M + 0.1:
                    unsafe = True
            if unsafe:
                wx, wy = float(centre[0]) - px_i, float(centre[1]) - py_i
                for j in range(n):
                    dx, dy = px_i - float(pos[j, 0]), py_i - float(pos[j, 1])
                    dist = math.hypot(dx, dy)
                    if j != i and dist < 1.2:
                        wx += dx / max(dist, 1e-3) * 1.5
                        wy += dy / max(dist, 1e-3) * 1.5
                err = math.atan2(wy, wx) - theta[i]
                err = (err + math.pi) % (2 * math.pi) - math.pi
                cmd_v[i] = 0.0
                cmd_w[i] = math.copysign(MAX_TURN_RAD_S * 0.7, err if abs(err) > 1e-3 else 1.0)
                cmd_until[i] = t + 0.3
            v[i] += min(max(cmd_v[i] - v[i], -dv), dv)
            w[i] += min(max(cmd_w[i] - w[i], -dw), dw)
        step = v[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1) * dt
        # a step that would bring two robots too close is not taken (they turn instead)
        new = pos + step
        for i in range(n):
            for j in range(n):
                if j == i:
                    continue
                d_new = math.hypot(new[i, 0] - pos[j, 0], new[i, 1] - pos[j, 1])
                if d_new < CLEARANCE_M and d_new < math.hypot(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1]):
                    new[i] = pos[i]
                    v[i] = 0.0
        pos = np.clip(new, lo, hi)
        theta = theta + w * dt
    t_s = np.arange(K, dtype=np.float64) * dt
    return [SimRobot(robot=r, phase_s=float(phases[i]), t_s=t_s, xy=xs[:, i].copy(), theta=th[:, i].copy())
            for i, r in enumerate(robots)]


def floor_area(cam_xy: Array) -> tuple[Array, Array]:
    """The floor the robots drive on: the cameras' (x, y) extent plus FLOOR_MARGIN_M."""
    return cam_xy.min(axis=0) - FLOOR_MARGIN_M, cam_xy.max(axis=0) + FLOOR_MARGIN_M


def fill_slots(scene: object, ci: int, b: int, t: Array, slots: NDArray[np.int64]) -> None:
    """Put the blobs of the scene's robots into camera ``ci``'s slots (n, 4, 2) for samples at ``t``
    (s after t0) of block ``b``, in place. Slots already holding a point are left alone."""
    robots: list[SimRobot] = getattr(scene, "robots", [])
    if not robots:
        return
    opts, rig = scene.opts, scene.rig  # type: ignore[attr-defined]
    cam = scene.cams[ci]  # type: ignore[attr-defined]
    W, H = rig.image.width, rig.image.height
    n = len(t)
    rng = np.random.default_rng(np.random.SeedSequence([opts.seed, ROBOT_STREAM, b, ci]))
    keys_l, uv_l, vis_l = [], [], []
    outer_l: list[bool] = []
    for r_i, sim in enumerate(robots):
        xy, th = sim.pose_at(t)
        offs = np.asarray(sim.robot.led_offsets_m)
        L = len(offs)
        X = np.zeros((n, L, 3))
        X[:, :, 0] = xy[:, 0:1] + offs[None, :] * np.cos(th)[:, None]
        X[:, :, 1] = xy[:, 1:2] + offs[None, :] * np.sin(th)[:, None]
        X[:, :, 2] = sim.robot.height_m
        uv, ok, _ = cam.project(X.reshape(-1, 3))
        uv = uv.reshape(n, L, 2)
        ok = ok.reshape(n, L)
        to_cam = cam.T_ref_cam[:3, 3][None, None, :] - X
        cosang = to_cam[:, :, 2] / np.linalg.norm(to_cam, axis=2)
        ang = np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0)))
        inside = (uv[..., 0] >= 0) & (uv[..., 0] <= W - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= H - 1)
        p = np.clip((opts.cutoff_deg - ang) / opts.fade_deg, 0.0, 1.0) if opts.fade_deg > 0 else \
            (ang < opts.cutoff_deg).astype(float)
        seen = ok & inside & (ang < opts.cutoff_deg) & sim.lit(t) & (rng.random((n, L)) < p)
        keys_l.append(r_i * 8 + np.arange(L))
        outer_l.extend(bool(abs(o) > 1e-9) for o in offs.tolist())
        uv_l.append(np.where(ok[..., None], uv, 0.0))
        vis_l.append(seen)
    keys = np.concatenate(keys_l)
    uv_all = np.concatenate(uv_l, axis=1)  # (n, B, 2)
    vis = np.concatenate(vis_l, axis=1)  # (n, B)
    noise = rng.normal(0.0, opts.noise_px, uv_all.shape)
    px = np.rint(uv_all + noise).astype(np.int64)
    px[..., 0] = np.clip(px[..., 0], 0, W - 1)
    px[..., 1] = np.clip(px[..., 1], 0, min(H - 1, ABSENT - 1))
    state: RobotSlots = scene.robot_slots  # type: ignore[attr-defined]
    held = state.held.get(ci, [-1] * SLOTS)
    col = {int(k): j for j, k in enumerate(keys)}
    busy = slots[:, :, 1] != ABSENT
    active = np.nonzero(vis.any(axis=1))[0]
    prev = -1
    for k in active.tolist():
        if k != prev + 1:  # a sample without robot blobs in between released every slot
            held = [-1] * SLOTS
        prev = k
        present = set(keys[vis[k]].tolist())
        new = [-1] * SLOTS
        for s in range(SLOTS):
            if not busy[k, s] and held[s] in present:
                new[s] = held[s]
        placed = set(new)
        for key in sorted(present - placed):
            free = [s for s in range(SLOTS) if new[s] < 0 and not busy[k, s]]
            if not free:
                break  # the sensor reports only 4 blobs
            new[free[0]] = key
        for s, key in enumerate(new):
            if key >= 0:
                j = col[key]
                if outer_l[j]:
                    state.outer_t.setdefault(key // 8, []).append(float(t[k]))
                slots[k, s] = px[k, j]
        held = new
    state.held[ci] = held if n and prev == n - 1 else [-1] * SLOTS
