"""The simulated world: true cameras, the press schedule, board poses and what each camera can see.

Frames: the reference frame is the rig's (z up, metres); camera frames are x right, y down, z forward;
the board frame has its LEDs in the z = 0 plane and the LED axis along +z. Times inside the simulator
are seconds relative to the capture start ``t0`` (``Scene.t0_s`` Unix s).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pixart_cli import cameras
from pixart_cli.errors import InvalidInput, UsageError
from pixart_cli.geometry import parse_transform, rotvec_to_matrix
from pixart_cli.models.rig import Rig
from pixart_cli.simulate.options import START_TIME_S, SimOptions
from pixart_cli.simulate.poses import make_T, small_rotation
from pixart_cli.simulate.robots import RobotSlots, SimRobot

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

MAX_POSE_DRAWS = 50
"""Board poses are redrawn (up to this many times) until at least one camera sees all its LEDs."""


@dataclass
class TrueCamera:
    """One camera as it really is, and its sampling clock."""

    name: str
    camera_id: int
    model: str
    values: Array  # (P,) true intrinsics, registry order
    T_ref_cam: Array  # (4, 4) camera frame -> reference frame
    phase_s: float  # time of sample 0, s after t0
    period_s: float  # true sample period, s (nominal / (1 + ppm))
    latency_s: float  # host receive delay, s

    def project(self, X_ref: Array) -> tuple[Array, NDArray[np.bool_], Array]:
        """Reference-frame points (N, 3) -> pixels (N, 2), mask (N,) valid and in front, X_cam (N, 3)."""
        R, t = self.T_ref_cam[:3, :3], self.T_ref_cam[:3, 3]
        X_cam = (np.asarray(X_ref, dtype=float) - t) @ R
        uv, ok = cameras.get(self.model).project(self.values, X_cam)
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        ok = np.asarray(ok, dtype=bool).reshape(-1) & (X_cam[:, 2] > 0) & np.isfinite(uv).all(axis=1)
        return uv, ok, X_cam


@dataclass
class Press:
    """One button press: a board pose held still (after an optional moving start)."""

    index: int
    t_press_s: float  # start of the lead, s after t0
    T_ref_board: Array  # (4, 4) final board pose
    tilted: bool
    tilt_deg: float
    moving: bool = False
    velocity_m_s: Array = field(default_factory=lambda: np.zeros(3))  # (3,) ref frame, while moving
    t_stop_s: float = 0.0  # end of the moving phase, s after t0


@dataclass
class Scene:
    """Everything fixed before the first sample is generated."""

    rig: Rig
    opts: SimOptions
    t0_s: float  # Unix time of relative time 0
    t_end_s: float  # capture length, s
    cams: list[TrueCamera]
    presses: list[Press]
    points_m: Array  # (L, 3) LEDs in the board frame, blink order
    win_start: Array  # (W,) LED on windows, sorted, s after t0
    win_end: Array  # (W,)
    win_press: NDArray[np.int64]  # (W,) press index
    win_led: NDArray[np.int64]  # (W,) LED index
    uv: Array  # (Pr, C, L, 2) noise-free projections of each press's final pose
    visible: NDArray[np.bool_]  # (Pr, C, L) geometry and LED emission allow a sighting
    p_detect: Array  # (Pr, C, L) per-sample detection probability (fades near the cut-off)
    angle_deg: Array  # (Pr, C, L) angle between the LED axis and the camera, deg
    sun_camera: int | None = None  # index into cams
    sun_uv: Array | None = None  # (2,) px
    silent: tuple[int, float, float] | None = None  # (camera index, start, end) s after t0
    stuck: tuple[int, int, int] | None = None  # (camera index, axis 0=x 1=y, value)
    robots: list[SimRobot] = field(default_factory=list)  # simulate/robots.py
    robot_slots: RobotSlots = field(default_factory=RobotSlots)


def true_cameras(rig: Rig, opts: SimOptions, rng: np.random.Generator) -> list[TrueCamera]:
    """Perturb the nominal rig into the truth (or copy it when ``opts.exact``), and draw clocks."""
    out: list[TrueCamera] = []
    for i, cam in enumerate(rig.cameras):
        if cam.pose_guess is None:
            raise InvalidInput(f"rig: cameras[{i}].pose_guess: camera {cam.name} has no pose; "
                               "the simulator needs one to place it")
        T = parse_transform(cam.pose_guess.value)
        model = cameras.get(cam.model)
        values = np.asarray(cam.values, dtype=float).copy()
        draws = rng.uniform(-1.0, 1.0, size=12)  # always drawn, so exact and perturbed runs share clocks
        if not opts.exact:
            values = _perturb_values(cam.model, model.params, values, draws, opts)
            lo, hi = model.bounds()
            values = np.clip(values, lo, hi)
            R = small_rotation(rng, math.radians(opts.rotation_deg)) @ T[:3, :3]
            T = make_T(R, T[:3, 3] + opts.position_m * draws[6:9])
        else:
            small_rotation(rng, 0.0)
        try:
            model.check(values)
        except ValueError as exc:
            raise InvalidInput(f"rig: cameras[{i}].values: {exc}") from None
        nominal = 1.0 / opts.rate_hz
        ppm = opts.clock_ppm * draws[9] * 1e-6
        out.append(TrueCamera(
            name=cam.name, camera_id=cam.camera_id, model=cam.model, values=values, T_ref_cam=T,
            phase_s=float(nominal * (draws[10] + 1.0) / 2.0), period_s=float(nominal / (1.0 + ppm)),
            latency_s=float(opts.latency_s * (1.0 + 0.5 * draws[11]))))
    return out


def _perturb_values(model: str, names: tuple[str, ...], values: Array, draws: Array,
                    opts: SimOptions) -> Array:
    """Focal lengths +-focal_frac (fv follows fu within 0.3 %), principal point +-pp_px, EUCM alpha
    uniform in [0, alpha_max]; distortion terms stay nominal."""
    v = values.copy()
    scale = 1.0 + opts.focal_frac * draws[0]
    for name_group, extra in ((("fu", "fx"), 0.0), (("fv", "fy"), 0.003 * draws[1])):
        for name in name_group:
            if name in names:
                v[names.index(name)] *= scale * (1.0 + extra)
    for name_group, d in ((("u0", "cx"), draws[2]), (("v0", "cy"), draws[3])):
        for name in name_group:
            if name in names:
                v[names.index(name)] += opts.pp_px * d
    if model == "eucm":
        v[names.index("alpha")] = opts.alpha_max * (draws[4] + 1.0) / 2.0
    return v


def led_view(T_ref_board: Array, cams: list[TrueCamera], points_m: Array, width: int, height: int,
             opts: SimOptions) -> tuple[Array, NDArray[np.bool_], Array, Array]:
    """What every camera sees of a board pose: uv (C, L, 2) px, visible (C, L), detection probability
    (C, L) and angle off the LED axis (C, L) deg. Visible = the model projects the point (valid mask,
    in front), inside the image, and within ``cutoff_deg`` of the LED axis (board +z)."""
    R, t = T_ref_board[:3, :3], T_ref_board[:3, 3]
    X = points_m @ R.T + t  # (L, 3) ref
    axis = R[:, 2]
    C, L = len(cams), len(points_m)
    uv = np.zeros((C, L, 2))
    vis = np.zeros((C, L), dtype=bool)
    ang = np.zeros((C, L))
    for ci, cam in enumerate(cams):
        u, ok, _ = cam.project(X)
        to_cam = cam.T_ref_cam[:3, 3] - X
        cosang = (to_cam @ axis) / np.linalg.norm(to_cam, axis=1)
        a = np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0)))
        inside = (u[:, 0] >= 0) & (u[:, 0] <= width - 1) & (u[:, 1] >= 0) & (u[:, 1] <= height - 1)
        uv[ci] = np.where(ok[:, None], u, 0.0)
        ang[ci] = a
        vis[ci] = ok & inside & (a < opts.cutoff_deg)
    if opts.fade_deg > 0:
        p = np.clip((opts.cutoff_deg - ang) / opts.fade_deg, 0.0, 1.0)
    else:
        p = np.ones_like(ang)
    return uv, vis, np.where(vis, p, 0.0), ang


def brightness(angle_deg: Array | float, half_angle_deg: float) -> Array:
    """Relative LED intensity at ``angle_deg`` off its axis: ``0.5 ** ((angle / half) ** 2)``, so 0.5
    at the half-intensity half-angle (17 deg for the 34 deg LED)."""
    return np.asarray(0.5 ** ((np.asarray(angle_deg) / half_angle_deg) ** 2))


def _footprint(cams: list[TrueCamera], margin: float) -> tuple[Array, Array]:
    xy = np.array([c.T_ref_cam[:2, 3] for c in cams])
    return xy.min(axis=0) - margin, xy.max(axis=0) + margin


def draw_pose(rng: np.random.Generator, tilted: bool, lo: Array, hi: Array, centre_b: Array,
              flat_height: float, opts: SimOptions) -> tuple[Array, float]:
    """A board pose (4, 4) with its centre uniform over the footprint [lo, hi] (x, y) and a random
    yaw; flat at ``flat_height`` facing up, or tilted about a random horizontal axis by up to
    ``max_tilt_deg`` at a height uniform in ``tilted_height_m``. Returns (T_ref_board, tilt deg)."""
    yaw = rng.uniform(-math.pi, math.pi)
    xy = rng.uniform(lo, hi)
    R = rotvec_to_matrix([0.0, 0.0, yaw])
    tilt = 0.0
    z = flat_height
    if tilted:
        tilt = rng.uniform(0.25, 1.0) * opts.max_tilt_deg
        direction = rng.uniform(-math.pi, math.pi)
        axis = np.array([math.cos(direction), math.sin(direction), 0.0])
        R = rotvec_to_matrix(axis * math.radians(tilt)) @ R
        z = rng.uniform(*opts.tilted_height_m)
    centre = np.array([xy[0], xy[1], z])
    return make_T(R, centre - R @ centre_b), tilt


def build_scene(rig: Rig, opts: SimOptions) -> Scene:
    """Draw the truth, the schedule and the poses for ``rig`` (deterministic for ``opts.seed``)."""
    root = np.random.SeedSequence([opts.seed, 0x5117])
    rng_rig, rng_sched, rng_pose, rng_fault = (np.random.default_rng(s) for s in root.spawn(4))
    _check_can_ids(rig)
    cams = true_cameras(rig, opts, rng_rig)
    points = np.asarray(rig.board.points_m, dtype=float)
    blink = rig.board.blink
    L = len(points)
    press_len = blink.lead_s + L * blink.period_s
    t0 = opts.start_time_s if opts.start_time_s is not None else START_TIME_S + float(
        np.floor(rng_sched.uniform(0, 1000)))
    starts, t_end = _press_schedule(opts, press_len, rng_sched)
    presses, uvs, viss, pds, angs = _draw_presses(rig, opts, cams, points, starts, rng_pose)
    _warn_unseen(presses, viss)
    win_start = np.array([p.t_press_s + blink.lead_s + k * blink.period_s
                          for p in presses for k in range(L)])
    scene = Scene(
        rig=rig, opts=opts, t0_s=float(t0), t_end_s=float(t_end), cams=cams, presses=presses,
        points_m=points, win_start=win_start, win_end=win_start + blink.on_s,
        win_press=np.repeat(np.arange(len(presses)), L), win_led=np.tile(np.arange(L), len(presses)),
        uv=np.array(uvs).reshape(-1, len(cams), L, 2), visible=np.array(viss, dtype=bool).reshape(-1, len(cams), L),
        p_detect=np.array(pds).reshape(-1, len(cams), L), angle_deg=np.array(angs).reshape(-1, len(cams), L))
    _schedule_faults(scene, rng_fault)
    if opts.robots:
        _add_robots(scene)
    return scene


def _check_can_ids(rig: Rig) -> None:
    """Every camera's two CAN ids must fit the 11-bit standard id space."""
    top = rig.can.base_id + 2 * max(c.camera_id for c in rig.cameras) + 1
    if top > 0x7FF:
        raise UsageError(f"simulate: camera ids up to {max(c.camera_id for c in rig.cameras)} at base "
                         f"{rig.can.base_id:#x} need CAN id {top:#x}, beyond the 11-bit 0x7FF")


def _press_schedule(opts: SimOptions, press_len: float,
                    rng: np.random.Generator) -> tuple[list[float], float]:
    """Press start times (lead-in, then press, gap, press, ...; with duration_s as many presses as
    fit) and the capture end, s after t0."""
    starts: list[float] = []
    t = opts.lead_in_s
    tail = 1.0
    while True:
        if opts.duration_s is not None:
            if t + press_len + tail > opts.duration_s:
                break
            if opts.robots and len(starts) >= opts.presses:  # a driving run: presses is a count
                break
        elif len(starts) >= opts.presses:
            break
        starts.append(t)
        t += press_len + rng.uniform(*opts.gap_s)
    if not starts and not (opts.robots and opts.presses == 0):
        raise UsageError(f"simulate: duration_s = {opts.duration_s} is too short for one press "
                         f"({opts.lead_in_s + press_len + tail:.1f} s)")
    t_end = opts.duration_s if opts.duration_s is not None else starts[-1] + press_len + tail
    return starts, t_end


def _draw_presses(rig: Rig, opts: SimOptions, cams: list[TrueCamera], points: Array,
                  starts: list[float], rng: np.random.Generator
                  ) -> tuple[list[Press], list[Array], list[NDArray[np.bool_]], list[Array], list[Array]]:
    """One press per start time: its board pose (planned or drawn), its optional moving start and
    what each camera sees of it (pixels, visibility, detection probability, LED angle)."""
    lo, hi = _footprint(cams, opts.footprint_margin_m)
    centre_b = points.mean(axis=0)
    flat_h = rig.board.height_m if rig.board.height_m is not None else 0.45
    W, H = rig.image.width, rig.image.height
    f_nom = float(np.mean([cameras.get(c.model).pinhole(c.values)[0] for c in cams]))
    cam_z = float(np.mean([c.T_ref_cam[2, 3] for c in cams]))
    presses: list[Press] = []
    uvs, viss, pds, angs = [], [], [], []
    for i, ts in enumerate(starts):
        tilted = bool(rng.random() < opts.tilted_fraction)
        if opts.plan_poses is not None:   # follow the plan (the draws above keep the other streams)
            flat, tilted = opts.plan_poses[i % len(opts.plan_poses)]
            T = np.asarray(flat, dtype=float).reshape(4, 4)
            tilt = float(np.degrees(np.arccos(np.clip(T[2, 2], -1.0, 1.0))))
            uv, vis, pd, ang = led_view(T, cams, points, W, H, opts)
        for _ in range(MAX_POSE_DRAWS if opts.plan_poses is None else 0):
            T, tilt = draw_pose(rng, tilted, lo, hi, centre_b, flat_h, opts)
            uv, vis, pd, ang = led_view(T, cams, points, W, H, opts)
            if vis.all(axis=1).any():
                break
        press = Press(index=i, t_press_s=ts, T_ref_board=T, tilted=tilted, tilt_deg=tilt)
        _maybe_moving(press, opts, rng, f_nom, cam_z)
        presses.append(press)
        uvs.append(uv)
        viss.append(vis)
        pds.append(pd)
        angs.append(ang)
    return presses, uvs, viss, pds, angs


def _maybe_moving(press: Press, opts: SimOptions, rng: np.random.Generator,
                  f_nom: float, cam_z: float) -> None:
    """With probability ``opts.moving_fraction`` give ``press`` a moving start: a floor-parallel
    velocity so that the image drifts ~moving_px per sample at the mean camera distance."""
    if rng.random() < opts.moving_fraction and opts.moving_s > 0:
        dist = max(cam_z - float(press.T_ref_board[2, 3]), 0.3)
        speed = opts.moving_px * opts.rate_hz / f_nom * dist
        heading = rng.uniform(-math.pi, math.pi)
        press.moving = True
        press.velocity_m_s = speed * np.array([math.cos(heading), math.sin(heading), 0.0])
        press.t_stop_s = press.t_press_s + opts.moving_s


def _warn_unseen(presses: list[Press], viss: list[NDArray[np.bool_]]) -> None:
    """Log the presses that no camera sees whole (usually bad camera pose guesses)."""
    unseen = [p.index for p, vis in zip(presses, viss, strict=True) if not vis.all(axis=1).any()]
    if unseen:
        log.warning("simulate: %d of %d presses (first: %d) are not fully seen by any camera; "
                    "check the cameras' pose guesses", len(unseen), len(presses), unseen[0])


def _add_robots(scene: Scene) -> None:
    """Choose ``opts.robots`` robots (the rig's, else defaults) and drive them over the floor."""
    from pixart_cli.simulate import robots as sim_robots

    opts, rig = scene.opts, scene.rig
    listed = list(rig.robots or [])
    chosen = listed[:opts.robots] if listed else sim_robots.default_robots(opts.robots)
    if len(chosen) < opts.robots:
        raise UsageError(f"simulate: robots = {opts.robots}, but the rig describes only {len(listed)}")
    lo_f, hi_f = sim_robots.floor_area(np.array([c.T_ref_cam[:2, 3] for c in scene.cams]))
    scene.robots = sim_robots.drive(chosen, scene.t_end_s, lo_f, hi_f, opts.seed)


def _camera_index(scene: Scene, camera_id: int, option: str) -> int:
    for ci, cam in enumerate(scene.cams):
        if cam.camera_id == camera_id:
            return ci
    ids = ", ".join(str(c.camera_id) for c in scene.cams)
    raise UsageError(f"simulate: {option} = {camera_id}: no such camera (ids {ids})")


def _schedule_faults(scene: Scene, rng: np.random.Generator) -> None:
    """Place the sun blob, the silent window and the stuck axis (draws always made, so enabling one
    fault does not move the others)."""
    opts = scene.opts
    W, H = scene.rig.image.width, scene.rig.image.height
    C = len(scene.cams)
    pick = rng.integers(0, C, size=3)
    sun_uv = rng.uniform([20.0, 20.0], [W - 21.0, H - 21.0])
    silent_start = rng.uniform(0.2, 0.6) * scene.t_end_s
    stuck_draw = rng.uniform(0.0, 1.0)
    if opts.sun or opts.sun_camera is not None:
        ci = (_camera_index(scene, opts.sun_camera, "sun_camera") if opts.sun_camera is not None
              else int(pick[0]))
        scene.sun_camera, scene.sun_uv = ci, sun_uv
    if opts.silent_camera is not None and opts.silent_duration_s > 0:
        ci = _camera_index(scene, opts.silent_camera, "silent_camera")
        start = opts.silent_start_s if opts.silent_start_s is not None else silent_start
        scene.silent = (ci, float(start), float(start + opts.silent_duration_s))
    if opts.stuck_camera is not None:
        ci = _camera_index(scene, opts.stuck_camera, "stuck_camera")
        axis = 0 if opts.stuck_axis == "x" else 1
        limit = W if axis == 0 else H
        value = opts.stuck_value if opts.stuck_value is not None else int(stuck_draw * (limit - 1))
        if not 0 <= value < limit:
            raise UsageError(f"simulate: stuck_value = {value}: expected 0..{limit - 1}")
        scene.stuck = (ci, axis, int(value))
