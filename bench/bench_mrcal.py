"""Cross-check of pixart's solver against mrcal on the same chessboard calibration problem.

``python -m bench mrcal`` (defaults: 4 cameras, 50 board poses, 0.3 px, radtan then pinhole);
``python -m bench.bench_mrcal --cameras N --frames K --seed S --noise PX --model radtan|pinhole``

Both solvers start from the SAME seed and minimise the same cost (equal weights, no regularisation,
no outlier rejection, camera 0 = reference frame), so they should land on the same minimum: the
figures printed are final rms_px of each, the projection difference between the two intrinsics over
a grid on each image, the camera-pose differences (mm, deg) with pixart's reported sigmas, and the
wall time of each with their ratio. mrcal runs in the system python (``/usr/bin/python3``, Debian's
python3-mrcal) through bench/mrcal_driver.py; if it is missing, this prints why and returns.
Conventions: docs/mrcal_crosscheck.md.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

SYSTEM_PYTHON = "/usr/bin/python3"
DRIVER = Path(__file__).with_name("mrcal_driver.py")
IMAGE = (1024, 768)                      # width, height, px
LENSMODELS = {"radtan": "LENSMODEL_OPENCV5", "pinhole": "LENSMODEL_PINHOLE"}
# radtan [fx fy cx cy k1 k2 p1 p2 k3] is mrcal's OPENCV5 [fx fy cx cy k1 k2 p1 p2 k3], same order


def mrcal_unavailable() -> str | None:
    """None when ``/usr/bin/python3 -c 'import mrcal'`` works, else the reason (one line)."""
    if not Path(SYSTEM_PYTHON).exists():
        return f"{SYSTEM_PYTHON} does not exist"
    try:
        r = subprocess.run([SYSTEM_PYTHON, "-I", "-c", "import mrcal"], capture_output=True, text=True,
                           timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"{SYSTEM_PYTHON} -c 'import mrcal' failed: {exc}"
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or ["?"])[-1]
        return f"{SYSTEM_PYTHON} cannot import mrcal ({last}); apt-get install python3-mrcal"
    return None


def mrcal_version() -> str:
    """The Debian package version of python3-mrcal, or "unknown"."""
    try:
        r = subprocess.run(["dpkg-query", "-W", "-f=${Version}", "python3-mrcal"],
                           capture_output=True, text=True, timeout=30)
        return r.stdout.strip() or "unknown"
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"


@dataclass
class Chessboard:
    """A synthetic chessboard calibration with known truth.

    ``problem``: the pixart Problem (seed values; camera 0 = reference; chain per camera c
    ``X_cam = T_ref_cam[c]^-1 T_ref_board[k] X_board``); ``values`` (C, P) true intrinsics;
    ``T_ref_cam`` (C, 4, 4) and ``T_ref_board`` (K, 4, 4) true poses; ``obs`` list of
    (frame, camera) in mrcal's order with ``uv`` (Nobs, H, W, 2) observed pixels; board of
    ``width`` x ``height`` corners at ``spacing`` m.
    """

    problem: Any
    model: str
    values: np.ndarray
    T_ref_cam: np.ndarray
    T_ref_board: np.ndarray
    obs: list[tuple[int, int]]
    uv: np.ndarray
    width: int
    height: int
    spacing: float
    noise_px: float


def board_points(width: int, height: int, spacing: float) -> np.ndarray:
    """(H*W, 3) board-frame corners, point i*W + j at (j*spacing, i*spacing, 0), as mrcal's
    ref_calibration_object(W, H, spacing) in row-major order."""
    jj, ii = np.meshgrid(np.arange(width), np.arange(height))
    return np.column_stack([jj.ravel() * spacing, ii.ravel() * spacing, np.zeros(width * height)])


def chessboard_problem(n_cameras: int = 4, n_frames: int = 50, seed: int = 0,
                       noise_px: float = 0.3, model: str = "radtan", width: int = 10,
                       height: int = 7, spacing: float = 0.04) -> Chessboard:
    """Cameras side by side 0.25 m apart looking along +z (slightly toed in), a ``width`` x
    ``height`` board 0.45-1.0 m in front of a random camera, centred on a random pixel of it,
    tilted up to ~40 deg; a (frame, camera) observation is kept only
    when the whole board is inside the image (mrcal's board observations are whole grids), frames
    seen by nobody are redrawn. Seeds: focal 2 %, centre 8 px, distortion 0, camera poses 3 cm /
    2 deg, board poses 2 cm / 2 deg off the truth."""
    from pixart_cli import cameras
    from pixart_cli.geometry import rotvec_to_matrix
    from pixart_cli.solver import CameraVar, Link, ObsBlock, PoseVar, Problem, SequenceVar

    rng = np.random.default_rng(seed)
    mdl = cameras.get(model)
    Wimg, Himg = IMAGE
    values = []
    for _ in range(n_cameras):
        f = rng.uniform(780, 820)
        vals = [f, f * rng.uniform(0.995, 1.005), Wimg / 2 + rng.normal(0, 6),
                Himg / 2 + rng.normal(0, 6)]
        if model == "radtan":
            vals += [rng.uniform(-0.25, -0.15), rng.uniform(0.05, 0.1), rng.normal(0, 1e-3),
                     rng.normal(0, 1e-3), rng.uniform(-0.02, 0.0)]
        values.append(np.array(vals))
    T_ref_cam = np.zeros((n_cameras, 4, 4))
    T_ref_cam[0] = np.eye(4)
    for c in range(1, n_cameras):
        T = np.eye(4)
        T[:3, :3] = rotvec_to_matrix([rng.normal(0, 0.02), -0.05 * c + rng.normal(0, 0.02),
                                      rng.normal(0, 0.02)])
        T[:3, 3] = [0.25 * c, rng.normal(0, 0.01), rng.normal(0, 0.01)]
        T_ref_cam[c] = T
    X = board_points(width, height, spacing)
    centre = X.mean(axis=0)
    boards: list[np.ndarray] = []
    obs: list[tuple[int, int]] = []
    uvs: list[np.ndarray] = []
    tries = 0
    while len(boards) < n_frames:
        tries += 1
        if tries > 100 * n_frames:
            raise RuntimeError("cannot place the boards in view; widen the images")
        Tb = np.eye(4)
        Tb[:3, :3] = rotvec_to_matrix([rng.uniform(-0.7, 0.7), rng.uniform(-0.7, 0.7),
                                       rng.uniform(-0.4, 0.4)])
        # centre the board on a random pixel of a random camera, 0.45-1.0 m deep
        cam = int(rng.integers(n_cameras))
        ray, _ = mdl.unproject(values[cam], [[rng.uniform(0, Wimg), rng.uniform(0, Himg)]])
        z = rng.uniform(0.45, 1.0)
        Tc = T_ref_cam[cam]
        pc = Tc[:3, :3] @ (ray[0] * z / ray[0, 2]) + Tc[:3, 3]
        Tb[:3, 3] = pc - Tb[:3, :3] @ centre
        Xr = X @ Tb[:3, :3].T + Tb[:3, 3]
        seen = []
        for c in range(n_cameras):
            Tc = T_ref_cam[c]
            Xc = (Xr - Tc[:3, 3]) @ Tc[:3, :3]
            uv, ok = mdl.project(values[c], Xc)
            inside = (ok.all() and (Xc[:, 2] > 0.1).all() and (uv[:, 0] > 5).all()
                      and (uv[:, 0] < Wimg - 6).all() and (uv[:, 1] > 5).all()
                      and (uv[:, 1] < Himg - 6).all())
            if inside:
                seen.append((c, uv))
        if not seen:
            continue
        k = len(boards)
        boards.append(Tb)
        for c, uv in seen:
            obs.append((k, c))
            uvs.append(uv + rng.normal(0, noise_px, uv.shape))
    T_ref_board = np.array(boards)
    uv_all = np.array(uvs).reshape(len(obs), height, width, 2)

    # the same seed for both solvers
    cams = []
    for c in range(n_cameras):
        v = np.array(values[c], dtype=float)
        v[:2] *= 1 + rng.normal(0, 0.02, 2)
        v[2:4] += rng.normal(0, 8.0, 2)
        v[4:] = 0.0
        cams.append(CameraVar(name=f"cam{c:02d}", model=model, values=v,
                              fixed=np.zeros(len(v), dtype=bool)))
    poses = []
    for c in range(n_cameras):
        T = T_ref_cam[c].copy()
        if c > 0:
            T[:3, :3] = rotvec_to_matrix(rng.normal(0, 0.035, 3)) @ T[:3, :3]
            T[:3, 3] += rng.normal(0, 0.03, 3)
        poses.append(PoseVar(name=f"cam{c:02d}", T=T, constant=(c == 0)))
    Tb0 = T_ref_board.copy()
    K = len(Tb0)
    Tb0[:, :3, :3] = rotvec_to_matrix(rng.normal(0, 0.035, (K, 3))) @ Tb0[:, :3, :3]
    Tb0[:, :3, 3] += rng.normal(0, 0.02, (K, 3))
    seq = SequenceVar(name="board", T=Tb0)
    blocks = []
    npt = width * height
    for c in range(n_cameras):
        ks = [i for i, (_, cc) in enumerate(obs) if cc == c]
        if not ks:
            continue
        frame = np.repeat([obs[i][0] for i in ks], npt).astype(np.int64)
        point = np.tile(np.arange(npt), len(ks)).astype(np.int64)
        uv = uv_all[ks].reshape(-1, 2)
        blocks.append(ObsBlock(camera=c, chain=[Link("pose", c, False), Link("seq", 0, True)],
                               seq=0, frame=frame, point=point, X=X[point], uv=uv,
                               sigma=np.full(len(uv), noise_px)))
    problem = Problem(cameras=cams, poses=poses, sequences=[seq], blocks=blocks)
    return Chessboard(problem, model, np.array(values), T_ref_cam, T_ref_board, obs, uv_all,
                      width, height, spacing, noise_px)


def _rt_mrcal(T: np.ndarray) -> list[float]:
    """Our 4x4 T_a_b to mrcal's rt_a_b = [rotvec, t] (rotation FIRST, unlike our rt)."""
    from pixart_cli.geometry import matrix_to_rotvec
    return [*matrix_to_rotvec(T[:3, :3]).tolist(), *T[:3, 3].tolist()]


def _T_from_mrcal(rt: Any) -> np.ndarray:
    """mrcal's rt_a_b = [rotvec, t] to our 4x4 T_a_b."""
    from pixart_cli.geometry import rotvec_to_matrix
    rt = np.asarray(rt, dtype=float)
    T = np.eye(4)
    T[:3, :3] = rotvec_to_matrix(rt[:3])
    T[:3, 3] = rt[3:]
    return T


def to_mrcal(cb: Chessboard, check_points: np.ndarray | None = None) -> dict:
    """The driver's input JSON for the SEED of ``cb.problem`` (read before solving it).

    Our T_ref_cam (X_ref = R X_cam + t) becomes mrcal's extrinsics rt_cam_ref = rt of T_ref_cam^-1
    (cameras 1.., camera 0 is mrcal's reference); our board sequence T_ref_board becomes mrcal's
    frames_rt_toref = rt of T_ref_board."""
    from pixart_cli.geometry import invert
    p = cb.problem
    ncam = len(p.cameras)
    return {
        "lensmodel": LENSMODELS[cb.model],
        "imagersizes": [list(IMAGE)] * ncam,
        "intrinsics": [np.asarray(c.values, dtype=float).tolist() for c in p.cameras],
        "extrinsics_rt_fromref": [_rt_mrcal(invert(p.poses[c].T)) for c in range(1, ncam)],
        "frames_rt_toref": [_rt_mrcal(T) for T in p.sequences[0].T],
        "board": {"width": cb.width, "height": cb.height, "spacing": cb.spacing},
        "observations": cb.uv.tolist(),
        "indices": [[k, c, c - 1] for k, c in cb.obs],
        "check_points": None if check_points is None else np.asarray(check_points).tolist(),
    }


def run_mrcal(payload: dict, workdir: Path) -> tuple[dict, float]:
    """Run the driver in the system python (isolated mode ``-I``: PYTHONPATH and the venv's
    packages stay out of it) on ``payload``; returns (its output, subprocess wall
    seconds including python start-up and the mrcal import)."""
    src = workdir / "mrcal_problem.json"
    dst = workdir / "mrcal_solution.json"
    src.write_text(json.dumps(payload))
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1"}   # one BLAS thread, as pixart's solve runs
    t0 = time.perf_counter()
    r = subprocess.run([SYSTEM_PYTHON, "-I", str(DRIVER), str(src), str(dst)], capture_output=True,
                       text=True, timeout=600, env=env)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"mrcal driver failed (exit {r.returncode}): {r.stderr.strip()[-2000:]}")
    out: dict = json.loads(dst.read_text())
    return out, wall


def rms_px(sol: Any) -> float:
    """Per-point distance RMS sqrt(mean(du^2 + dv^2)) over the used points of a pixart Solution."""
    sq, n = 0.0, 0
    for r, ok, out in zip(sol.residuals, sol.valid, sol.outlier, strict=True):
        m = ok & ~out
        sq += float(np.sum(r[m] ** 2))
        n += int(m.sum())
    return float(np.sqrt(sq / n))


def seed_rms_px(problem: Any) -> float:
    """Per-point distance RMS (px) of ``problem`` at its current values, computed directly with
    our camera models and 4x4 chains (independent of the solver's residual code)."""
    from pixart_cli import cameras
    from pixart_cli.geometry import invert

    sq, n = 0.0, 0
    for b in problem.blocks:
        cam = problem.cameras[b.camera]
        T_cam_ref = invert(problem.poses[b.chain[0].index].T)
        T = T_cam_ref @ problem.sequences[b.seq].T[b.frame]                # (M, 4, 4)
        Xc = np.einsum("mij,mj->mi", T[:, :3, :3], b.X) + T[:, :3, 3]
        uv, _ = cameras.get(cam.model).project(cam.values, Xc)
        sq += float(np.sum((uv - b.uv) ** 2))
        n += len(b.uv)
    return float(np.sqrt(sq / n))


def image_grid(nx: int = 16, ny: int = 12, margin: float = 10.0) -> np.ndarray:
    """(nx*ny, 2) pixels on a regular grid over the image, ``margin`` px from the edges."""
    u = np.linspace(margin, IMAGE[0] - 1 - margin, nx)
    v = np.linspace(margin, IMAGE[1] - 1 - margin, ny)
    uu, vv = np.meshgrid(u, v)
    return np.column_stack([uu.ravel(), vv.ravel()])


def _block(names: list[str], prefix: str, comps: tuple[str, ...]) -> list[int]:
    return [names.index(f"{prefix}.{c}") for c in comps]


@dataclass
class Comparison:
    """Per camera (C,) arrays: projection difference max/rms px over the grid, projection sigma
    (median over the grid, px, distance), camera position / rotation difference (mm, deg) and
    pixart's sigmas of them (sqrt of the trace of the 3x3 covariance, mm, deg)."""

    proj_max: np.ndarray
    proj_rms: np.ndarray
    proj_sigma: np.ndarray
    pos_mm: np.ndarray
    rot_deg: np.ndarray
    pos_sigma_mm: np.ndarray
    rot_sigma_deg: np.ndarray
    truth_proj_max: np.ndarray       # pixart's solution against the true intrinsics, px
    proj_ratio_max: np.ndarray       # max over the grid of (pixart - mrcal distance) / sigma
    truth_ratio_max: np.ndarray      # max over the grid of (pixart - truth distance) / sigma


def compare(cb: Chessboard, sol: Any, mr: dict) -> Comparison:
    """Compare pixart's ``sol`` (of ``cb.problem``) with mrcal's output ``mr``.

    Intrinsics: the grid pixels are unprojected with pixart's intrinsics to rays, which are
    projected with mrcal's intrinsics (our implementation of the same model, which the caller may
    check against mrcal.project via check_points); the distance is the difference. Its 1-sigma is
    sqrt(trace(J C J^T)) with J = d(uv)/d(intrinsics) at those rays and C pixart's covariance of
    that camera's intrinsics. Extrinsics: T_ref_cam of each camera from both."""
    from pixart_cli import cameras
    from pixart_cli.geometry import invert, rotation_difference

    mdl = cameras.get(cb.model)
    p = sol.problem
    names = list(sol.param_names)
    cov = np.asarray(sol.covariance)
    grid = image_grid()
    C = len(p.cameras)
    out = {k: np.zeros(C) for k in ("pm", "pr", "ps", "tm", "dp", "dr", "sp", "sr", "qm", "qt")}
    for c, cam in enumerate(p.cameras):
        v_px = np.asarray(cam.values, dtype=float)
        v_mr = np.asarray(mr["intrinsics"][c], dtype=float)
        rays, ok = mdl.unproject(v_px, grid)
        uv_mr, ok2 = mdl.project(v_mr, rays)
        uv_px, _ = mdl.project(v_px, rays)
        uv_tr, _ = mdl.project(cb.values[c], rays)
        m = ok & ok2
        d = np.linalg.norm(uv_mr[m] - uv_px[m], axis=1)
        out["pm"][c], out["pr"][c] = d.max(), np.sqrt(np.mean(d ** 2))
        dt = np.linalg.norm(uv_tr[m] - uv_px[m], axis=1)
        out["tm"][c] = dt.max()
        if cov.size:
            idx = _block(names, cam.name, mdl.params)
            _, _, _, J = mdl.project_jacobian(v_px, rays[m])
            Cc = cov[np.ix_(idx, idx)]
            sig = np.sqrt(np.einsum("nij,jk,nik->n", J, Cc, J))
            out["ps"][c] = float(np.median(sig))
            out["qm"][c] = float(np.max(d / sig))
            out["qt"][c] = float(np.max(dt / sig))
        T_px = p.poses[c].T
        T_mr = np.eye(4) if c == 0 else invert(_T_from_mrcal(mr["extrinsics_rt_fromref"][c - 1]))
        out["dp"][c] = 1e3 * np.linalg.norm(T_px[:3, 3] - T_mr[:3, 3])
        out["dr"][c] = np.degrees(np.linalg.norm(rotation_difference(T_px[:3, :3], T_mr[:3, :3])))
        if c > 0 and cov.size:
            it = _block(names, f"pose:{p.poses[c].name}", ("tx", "ty", "tz"))
            ir = _block(names, f"pose:{p.poses[c].name}", ("rx", "ry", "rz"))
            out["sp"][c] = 1e3 * np.sqrt(np.trace(cov[np.ix_(it, it)]))
            out["sr"][c] = np.degrees(np.sqrt(np.trace(cov[np.ix_(ir, ir)])))
    return Comparison(out["pm"], out["pr"], out["ps"], out["dp"], out["dr"], out["sp"], out["sr"],
                      out["tm"], out["qm"], out["qt"])


def solve_pixart(cb: Chessboard, covariance: bool = True) -> tuple[Any, float]:
    """Solve ``cb.problem`` in place with pixart (no outlier rejection, linear loss, as mrcal is
    run); returns (Solution, wall seconds)."""
    from pixart_cli.solver import SolveOptions, solve
    opts = SolveOptions(outlier_rejection=False, compute_covariance=covariance)
    t0 = time.perf_counter()
    sol = solve(cb.problem, opts)
    return sol, time.perf_counter() - t0


def run_case(n_cameras: int, n_frames: int, seed: int, noise_px: float, model: str) -> None:
    """Build one problem, solve it both ways and print the comparison."""
    import copy

    cb = chessboard_problem(n_cameras, n_frames, seed, noise_px, model)
    n_pts = sum(len(b.uv) for b in cb.problem.blocks)
    print(f"problem: {n_cameras} {model} cameras {IMAGE[0]}x{IMAGE[1]}, {len(cb.T_ref_board)} board "
          f"poses of a {cb.width}x{cb.height} chessboard ({cb.spacing * 1e3:.0f} mm), "
          f"{len(cb.obs)} board observations, {n_pts} points, noise {noise_px} px, seed {seed}")
    payload = to_mrcal(cb)
    seed_px = seed_rms_px(cb.problem)
    timing = copy.deepcopy(cb)
    with tempfile.TemporaryDirectory() as tmp:
        mr, wall_mr = run_mrcal(payload, Path(tmp))
    solve_pixart(copy.deepcopy(cb), covariance=False)     # warm-up (imports, caches)
    _, t_px = solve_pixart(timing, covariance=False)        # timing run: no covariance, as mrcal
    sol, t_px_cov = solve_pixart(cb, covariance=True)
    cmp = compare(cb, sol, mr)
    r_px = rms_px(sol)
    print(f"mrcal {mrcal_version()}: rms_px {mr['rms_px']:.6f} (mrcal's own per-coordinate figure "
          f"{mr['rms_mrcal']:.6f} = rms_px/sqrt(2); recomputed with mrcal.project "
          f"{mr['rms_px_reprojected']:.6f}), outliers {mr['noutliers']}")
    print(f"seed (same initial values): rms_px {seed_px:.4f} by pixart's models, "
          f"{mr['rms_px_seed']:.4f} by mrcal.project")
    print(f"pixart: rms_px {r_px:.6f}, {sol.status}, {sol.iterations} iterations; "
          f"relative rms difference {abs(r_px - mr['rms_px']) / mr['rms_px']:.2e}")
    print(f"{'cam':>4s} {'dproj max':>10s} {'dproj rms':>10s} {'proj sigma':>11s} "
          f"{'dpos mm':>9s} {'pos sig mm':>11s} {'drot deg':>9s} {'rot sig deg':>12s} "
          f"{'truth max':>10s} {'truth/sig':>10s}")
    for c in range(n_cameras):
        print(f"{c:4d} {cmp.proj_max[c]:10.2e} {cmp.proj_rms[c]:10.2e} {cmp.proj_sigma[c]:11.4f} "
              f"{cmp.pos_mm[c]:9.2e} {cmp.pos_sigma_mm[c]:11.4f} {cmp.rot_deg[c]:9.2e} "
              f"{cmp.rot_sigma_deg[c]:12.5f} {cmp.truth_proj_max[c]:10.4f} "
              f"{cmp.truth_ratio_max[c]:10.2f}")
    print("  (dproj: pixart vs mrcal intrinsics over a 16x12 image grid, px; proj sigma: pixart's "
          "median 1-sigma there; truth max: pixart vs the true model, px, and the largest of its ratios to the sigma)")
    print(f"time: pixart solve {t_px:.3f} s (with covariance {t_px_cov:.3f} s), mrcal.optimize "
          f"{mr['seconds']:.3f} s (subprocess with python start-up {wall_mr:.3f} s); "
          f"pixart/mrcal {t_px / mr['seconds']:.2f}")


# ---------------------------------------------------------------- the lab's 4-point board geometry

LAB_SPACING = 0.2        # m, side of the 2 x 2 square board used for the lab-geometry comparison


def lab_square_problem(n_side: int, n_presses: int, seed: int = 0, model: str = "pinhole",
                       noise_px: float = 0.15) -> Chessboard:
    """The lab's geometry (``pixart_cli.testing.synthetic``: ceiling cameras on an ``n_side`` grid
    looking down, boards at 0.45 m, 40 % tilted) with a 2 x 2 square board of ``LAB_SPACING``
    (mrcal's calibration object must be a square-spaced grid; 4 points per board pose as the
    lab's). Only complete views (all 4 points seen) are kept, board poses without one are dropped,
    and the whole problem is expressed in camera 0's frame (camera 0 = mrcal's reference)."""
    from pixart_cli import cameras
    from pixart_cli.geometry import invert
    from pixart_cli.solver import Link, ObsBlock
    from pixart_cli.testing.synthetic import board_poses, lab_cameras, make_problem

    rng = np.random.default_rng(seed)
    spacing = 1.0 if n_side == 2 else 0.8
    Tc = lab_cameras(n_side, spacing, 2.7, rng)
    mdl = cameras.get(model)
    values = [mdl.from_pinhole(f, f * rng.uniform(0.995, 1.005), 512 + rng.normal(0, 5),
                               384 + rng.normal(0, 5)) for f in rng.uniform(1190, 1230, len(Tc))]
    if model == "radtan":
        for v in values:
            v[4:6] = [rng.uniform(-0.05, -0.02), rng.uniform(0.0, 0.01)]
    margin = -0.2 * spacing if n_side == 2 else 0.0
    lo = np.array([-margin, -margin])
    hi = np.array([(n_side - 1) * spacing + margin] * 2)
    Tb = board_poses(int(n_presses * 2.0) + 20, lo, hi, 0.45, 0.4, rng)
    X = board_points(2, 2, LAB_SPACING)
    prob, truth = make_problem(Tc, model, values, Tb, rng, noise_px=noise_px, board=X,
                               min_points=4)
    # complete views only, in mrcal's order (by board pose, then camera)
    views: dict[tuple[int, int], np.ndarray] = {}
    for blk in prob.blocks:
        for k in np.unique(blk.frame):
            m = blk.frame == k
            if m.sum() == 4 and np.array_equal(blk.point[m], np.arange(4)):
                views[(int(k), blk.camera)] = blk.uv[m]
    frames = sorted({k for k, _ in views})[:n_presses]
    fmap = {k: i for i, k in enumerate(frames)}
    obs = sorted((fmap[k], c) for k, c in views if k in fmap)
    uv = np.array([views[(frames[k], c)] for k, c in obs]).reshape(len(obs), 2, 2, 2)
    T0inv = invert(prob.poses[0].T)
    for p in prob.poses:
        p.T = T0inv @ p.T
    seq = prob.sequences[0]
    seq.T = T0inv @ seq.T[frames]
    Tref_cam = np.array([T0inv @ T for T in truth.T_world_cam])
    Tref_board = np.array([T0inv @ truth.T_world_board[k] for k in frames])
    blocks = []
    for c in range(len(prob.cameras)):
        ks = [i for i, (_, cc) in enumerate(obs) if cc == c]
        if not ks:
            continue
        frame = np.repeat([obs[i][0] for i in ks], 4).astype(np.int64)
        point = np.tile(np.arange(4), len(ks)).astype(np.int64)
        blocks.append(ObsBlock(camera=c, chain=[Link("pose", c, False), Link("seq", 0, True)],
                               seq=0, frame=frame,
                               point=point, X=X[point], uv=uv[ks].reshape(-1, 2),
                               sigma=np.full(len(frame), noise_px)))
    prob.blocks = blocks
    return Chessboard(prob, model, np.array(truth.values), Tref_cam, Tref_board, obs, uv, 2, 2,
                      LAB_SPACING, noise_px)


def _cpu_ours(cb: Chessboard) -> tuple[Any, float]:
    """Solve a copy of ``cb.problem`` as mrcal is run (no rejection, no covariance); returns the
    Solution and the process CPU seconds of ``solve``."""
    import copy

    from pixart_cli.solver import SolveOptions, solve
    prob = copy.deepcopy(cb.problem)
    c0 = time.process_time()
    sol = solve(prob, SolveOptions(outlier_rejection=False, compute_covariance=False))
    return sol, time.process_time() - c0


def lab_speed(n_side: int, n_presses: int, model: str, rounds: int = 3, seed: int = 0) -> dict:
    """CPU seconds of pixart's solve and of mrcal.optimize on the same lab-geometry problem from
    the same seed, ``rounds`` interleaved rounds; medians, final costs (px^2, unwhitened) and the
    ratio."""
    return {"model": model, **speed(lab_square_problem(n_side, n_presses, seed, model), rounds)}


def speed(cb: Chessboard, rounds: int = 3) -> dict:
    """:func:`lab_speed` on any problem of this module (the lab's 2x2 board or a chessboard)."""
    payload = to_mrcal(cb)
    _cpu_ours(cb)                                           # warm-up (imports, caches)
    ours, theirs = [], []
    sol = mr = None
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(rounds):
            sol, t = _cpu_ours(cb)
            ours.append(t)
            mr, _ = run_mrcal(payload, Path(tmp))
            theirs.append(float(mr["cpu_seconds"]))
    assert sol is not None and mr is not None
    s2 = cb.noise_px ** 2
    return {"cameras": len(cb.problem.cameras), "frames": len(cb.T_ref_board),
            "views": len(cb.obs), "points": sum(len(b.uv) for b in cb.problem.blocks),
            "ours_cpu": statistics.median(ours), "mrcal_cpu": statistics.median(theirs),
            "ours_cost": float(sol.final_cost) * s2, "mrcal_cost": float(mr["cost"]),
            "ours_iterations": sol.iterations, "ours_status": sol.status}


def print_lab_speed(cases: list[tuple[int, int, str]], rounds: int = 3) -> None:
    print(f"lab geometry, 2x2 square board ({LAB_SPACING * 1e3:.0f} mm), same seed and cost; CPU "
          f"seconds, medians of {rounds} interleaved rounds, one BLAS thread each")
    print(f"{'cams':>4s} {'model':8s} {'frames':>6s} {'points':>6s} {'pixart s':>9s} "
          f"{'mrcal s':>8s} {'ratio':>6s} {'cost pixart':>12s} {'cost mrcal':>12s} {'rel dcost':>9s}")
    for n_side, n_presses, model in cases:
        r = lab_speed(n_side, n_presses, model, rounds)
        d = abs(r["ours_cost"] - r["mrcal_cost"]) / r["mrcal_cost"]
        print(f"{r['cameras']:4d} {model:8s} {r['frames']:6d} {r['points']:6d} "
              f"{r['ours_cpu']:9.3f} {r['mrcal_cpu']:8.3f} {r['ours_cpu'] / r['mrcal_cpu']:6.2f} "
              f"{r['ours_cost']:12.6f} {r['mrcal_cost']:12.6f} {d:9.1e}", flush=True)
    print("  (ratio = pixart / mrcal CPU time; cost = 0.5 sum |q - q_obs|^2 in px^2 at each "
          "solver's own final state)")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m bench mrcal")
    ap.add_argument("--cameras", type=int, default=4)
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--noise", type=float, default=0.3)
    ap.add_argument("--model", choices=sorted(LENSMODELS), default=None,
                    help="default: radtan, then pinhole")
    ap.add_argument("--lab-only", action="store_true",
                    help="only the lab-geometry speed comparison (4 and 16 cameras)")
    ap.add_argument("--rounds", type=int, default=3, help="rounds of the lab speed comparison")
    args = ap.parse_args([] if argv is None else argv)
    reason = mrcal_unavailable()
    if reason is not None:
        print(f"mrcal cross-check skipped: {reason}")
        return
    try:
        from pixart_cli.solver import solve  # noqa: F401
    except ImportError as exc:
        print(f"mrcal cross-check skipped: pixart_cli.solver.solve is not importable ({exc})")
        return
    models = [args.model] if args.model else ["radtan", "pinhole"]
    if not args.lab_only:
        for model in models:
            run_case(args.cameras, args.frames, args.seed, args.noise, model)
    print_lab_speed([(n_side, presses, model) for model in models
                     for n_side, presses in ((2, 223), (4, 683))], args.rounds)


if __name__ == "__main__":
    main(sys.argv[1:])
