"""Synthetic calibration problems with known truth, for the solver's tests and benchmark.

World frame: floor at z = 0, z up (m). Cameras hang from the ceiling looking down (camera z axis =
world -z), yawed; the board (the lab's 4 IR LEDs, 0.262 x 0.12 m) rides at ``board_z`` above the
floor, flat or tilted. Each block's chain is ``[{cam_i, direct: false}, {board, direct: true}]``:
``X_cam = T_world_cam^-1 T_world_board X_board``; pose 0 (the first camera) is constant.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from pixart_cli import cameras
from pixart_cli.geometry import rot_z, rotvec_to_matrix
from pixart_cli.solver.problem import (
    CameraVar,
    Link,
    ObsBlock,
    PoseVar,
    Problem,
    SequenceVar,
)

log = logging.getLogger(__name__)

LAB_BOARD = np.array([[0.0, 0.12, 0.0], [0.0, 0.0, 0.0], [0.262, 0.0, 0.0], [0.262, 0.12, 0.0]])
IMAGE = (1024, 768)


@dataclass
class Truth:
    """True values: ``values`` per camera (P,), ``T_world_cam`` (C,4,4), ``T_world_board`` (K,4,4)."""

    values: list[np.ndarray]
    T_world_cam: np.ndarray
    T_world_board: np.ndarray


def ceiling_pose(x: float, y: float, height: float, yaw: float, tilt: np.ndarray | None = None
                 ) -> np.ndarray:
    """T_world_cam of a camera at (x, y, height) looking straight down, yawed by ``yaw`` rad,
    optionally tilted by a small rotation vector ``tilt`` (camera frame)."""
    R_down = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])   # cam z -> world -z
    R = rot_z(yaw) @ R_down
    if tilt is not None:
        R = R @ rotvec_to_matrix(tilt)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [x, y, height]
    return T


def lab_cameras(n_side: int, spacing: float, height: float, rng: np.random.Generator
                ) -> np.ndarray:
    """(n_side^2, 4, 4) camera poses on a square grid, each yawed 90 deg more than the last."""
    Ts: list[np.ndarray] = []
    for i in range(n_side):
        for j in range(n_side):
            k = len(Ts)
            Ts.append(ceiling_pose(j * spacing, i * spacing, height + rng.normal(0, 0.05),
                                   k * np.pi / 2 + rng.normal(0, 0.03), rng.normal(0, 0.02, 3)))
    return np.array(Ts)


def board_poses(n: int, lo: np.ndarray, hi: np.ndarray, board_z: float, tilted: float,
                rng: np.random.Generator, max_tilt: float = 0.5) -> np.ndarray:
    """(n,4,4) board poses uniform in the box [lo, hi] (x, y) at height board_z, random yaw; a
    fraction ``tilted`` tilted by up to ``max_tilt`` rad about a random horizontal axis."""
    out = np.zeros((n, 4, 4))
    for k in range(n):
        R = rot_z(rng.uniform(-np.pi, np.pi))
        if rng.random() < tilted:
            ax = rng.uniform(-np.pi, np.pi)
            R = rotvec_to_matrix(rng.uniform(0.15, max_tilt) * np.array([np.cos(ax), np.sin(ax), 0])) @ R
        out[k, :3, :3] = R
        out[k, :3, 3] = [*rng.uniform(lo, hi), board_z]
        out[k, 3, 3] = 1.0
    return out


def make_problem(T_world_cam: np.ndarray, model: str, values: list[np.ndarray],
                 T_world_board: np.ndarray, rng: np.random.Generator, noise_px: float = 0.15,
                 board: np.ndarray = LAB_BOARD, fixed: np.ndarray | None = None,
                 perturb: float = 1.0, planar_z: float | None = None, max_led_angle: float = 0.8,
                 image: tuple[int, int] = IMAGE, min_points: int = 4,
                 outlier_fraction: float = 0.0) -> tuple[Problem, Truth]:
    """Project the board into every camera (in the image, in front, within ``max_led_angle`` rad
    of the LED axis), add Gaussian pixel noise ``noise_px`` (sigma set to it), optionally replace a
    fraction of points by gross outliers (10-80 px away), and start from the truth perturbed by
    ``perturb`` times (intrinsics 2 % focal / 8 px centre / 0.03 alpha; camera poses 5 cm / 2 deg;
    boards 2 cm / 2 deg). Presses with fewer than ``min_points`` observations are removed."""
    mdl = cameras.get(model)
    C = len(T_world_cam)
    obs: list[list[tuple[int, int, np.ndarray, np.ndarray]]] = [[] for _ in range(C)]
    counts = np.zeros(len(T_world_board), dtype=int)
    per_frame: list[list[tuple[int, int, np.ndarray, np.ndarray]]] = []
    for k, Tb in enumerate(T_world_board):
        Xw = board @ Tb[:3, :3].T + Tb[:3, 3]
        nrm = Tb[:3, 2]
        items = []
        for c in range(C):
            Tc = T_world_cam[c]
            Xc = (Xw - Tc[:3, 3]) @ Tc[:3, :3]
            uv, ok = mdl.project(values[c], Xc)
            to_cam = Tc[:3, 3] - Xw
            cosang = to_cam @ nrm / np.linalg.norm(to_cam, axis=1)
            ok &= (Xc[:, 2] > 0.1) & (cosang > np.cos(max_led_angle))
            ok &= (uv[:, 0] >= 0) & (uv[:, 0] <= image[0] - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= image[1] - 1)
            for i in np.flatnonzero(ok):
                items.append((c, int(i), board[i], uv[i]))
        counts[k] = len(items)
        per_frame.append(items)
    keep = np.flatnonzero(counts >= min_points)
    T_world_board = T_world_board[keep]
    for newk, kk in enumerate(keep.tolist()):
        for c, led, X, uv in per_frame[kk]:
            obs[c].append((newk, led, X, uv))
    blocks = []
    for c in range(C):
        if not obs[c]:
            continue
        frame = np.array([o[0] for o in obs[c]], dtype=np.int64)
        point = np.array([o[1] for o in obs[c]], dtype=np.int64)
        X = np.array([o[2] for o in obs[c]], dtype=float)
        uv = np.array([o[3] for o in obs[c]], dtype=float)
        uv = uv + rng.normal(0.0, noise_px, uv.shape)
        if outlier_fraction > 0:
            bad = rng.random(len(uv)) < outlier_fraction
            ang = rng.uniform(0, 2 * np.pi, int(bad.sum()))
            dist = rng.uniform(10.0, 80.0, int(bad.sum()))
            uv[bad] += np.stack([np.cos(ang), np.sin(ang)], axis=1) * dist[:, None]
        blocks.append(ObsBlock(camera=c, chain=[Link("pose", c, False), Link("seq", 0, True)],
                               seq=0, frame=frame, point=point, X=X, uv=uv,
                               sigma=np.full(len(uv), max(noise_px, 1e-3))))
    names = mdl.params
    cams = []
    for c in range(C):
        v0 = np.array(values[c], dtype=float)
        v = v0.copy()
        for j, nm in enumerate(names):
            if nm in ("fu", "fv", "fx", "fy"):
                v[j] *= 1.0 + perturb * rng.normal(0, 0.02)
            elif nm in ("u0", "v0", "cx", "cy"):
                v[j] += perturb * rng.normal(0, 8.0)
            elif nm == "alpha":
                v[j] = np.clip(v[j] + perturb * rng.normal(0, 0.03), 0.0, 1.0)
        fx = np.zeros(len(names), dtype=bool) if fixed is None else np.array(fixed, dtype=bool)
        v = np.where(fx, v0, v)
        cams.append(CameraVar(name=f"cam{c:02d}", model=model, values=v, fixed=fx))
    poses = []
    for c in range(C):
        T = T_world_cam[c].copy()
        if c > 0:
            T[:3, 3] += perturb * rng.normal(0, 0.05, 3)
            T[:3, :3] = rotvec_to_matrix(perturb * rng.normal(0, 0.035, 3)) @ T[:3, :3]
        poses.append(PoseVar(name=f"cam{c:02d}", T=T, constant=(c == 0)))
    Tb0 = T_world_board.copy()
    K = len(Tb0)
    if planar_z is None:
        Tb0[:, :3, 3] += perturb * rng.normal(0, 0.02, (K, 3))
        Tb0[:, :3, :3] = rotvec_to_matrix(perturb * rng.normal(0, 0.035, (K, 3))) @ Tb0[:, :3, :3]
    else:
        Tb0[:, :2, 3] += perturb * rng.normal(0, 0.02, (K, 2))
        Tb0[:, :3, :3] = np.array([rot_z(a) for a in perturb * rng.normal(0, 0.035, K)]) @ Tb0[:, :3, :3]
    seq = SequenceVar(name="board", T=Tb0, planar_z=planar_z)
    truth = Truth([np.array(v, dtype=float) for v in values], np.array(T_world_cam), T_world_board)
    return Problem(cameras=cams, poses=poses, sequences=[seq], blocks=blocks), truth


def lab_problem(n_presses: int = 100, seed: int = 0, n_side: int = 2, spacing: float = 1.0,
                model: str = "eucm", noise_px: float = 0.15, tilted: float = 0.4,
                perturb: float = 1.0, planar: bool = False, outlier_fraction: float = 0.0
                ) -> tuple[Problem, Truth]:
    """The lab (n_side=2: 4 cameras on a 1 m square at ~2.7 m) or a grid (n_side=4: 16 cameras),
    EUCM alpha ~0.55 with beta fixed (or pinhole), boards at 0.45 m."""
    rng = np.random.default_rng(seed)
    Tc = lab_cameras(n_side, spacing, 2.7, rng)
    C = len(Tc)
    mdl = cameras.get(model)
    values = []
    fixed = np.zeros(mdl.n_params, dtype=bool)
    for _ in range(C):
        f = rng.uniform(1190, 1230)
        if model == "eucm":
            values.append(np.array([rng.uniform(0.5, 0.6), 1.05, f, f * rng.uniform(0.995, 1.005),
                                    512 + rng.normal(0, 5), 384 + rng.normal(0, 5)]))
        else:
            values.append(mdl.from_pinhole(f, f, 512 + rng.normal(0, 5), 384 + rng.normal(0, 5)))
    if model == "eucm":
        fixed[1] = True
    # the lab's presses sit where the 4 footprints overlap; the grid's cover the whole grid
    margin = -0.2 * spacing if n_side == 2 else 0.0
    lo = np.array([-margin, -margin])
    hi = np.array([(n_side - 1) * spacing + margin] * 2)
    # draw extra poses: some are seen by no camera and are dropped
    Tb = board_poses(int(n_presses * 1.6) + 10, lo, hi, 0.45, 0.0 if planar else tilted, rng)
    prob, truth = make_problem(Tc, model, values, Tb, rng, noise_px=noise_px, fixed=fixed,
                               perturb=perturb, planar_z=0.45 if planar else None,
                               outlier_fraction=outlier_fraction)
    K = min(n_presses, len(truth.T_world_board))
    return _truncate(prob, truth, K)


def _truncate(prob: Problem, truth: Truth, K: int) -> tuple[Problem, Truth]:
    """Keep the first K board frames."""
    seq = prob.sequences[0]
    seq.T = seq.T[:K]
    truth.T_world_board = truth.T_world_board[:K]
    blocks = []
    for b in prob.blocks:
        m = b.frame < K
        if not m.any():
            continue
        blocks.append(ObsBlock(b.camera, b.chain, b.seq, b.frame[m], b.point[m], b.X[m], b.uv[m],
                               b.sigma[m]))
    prob.blocks = blocks
    return prob, truth
