"""Run mrcal's optimizer on a board-calibration problem given as JSON (docs/mrcal_crosscheck.md).

Run with the SYSTEM python that has Debian's ``python3-mrcal`` (2.2), never our venv::

    /usr/bin/python3 bench/mrcal_driver.py problem.json solution.json

This file imports only the standard library, numpy and mrcal, so it runs outside the venv.

Input JSON (everything in mrcal's own conventions; the caller converts):

- ``lensmodel``: "LENSMODEL_OPENCV5" (intrinsics fx fy cx cy k1 k2 p1 p2 k3) or "LENSMODEL_PINHOLE"
- ``imagersizes``: (Ncam, 2) int, width height per camera
- ``intrinsics``: (Ncam, P) seed
- ``extrinsics_rt_fromref``: (Ncam-1, 6) seed of rt_cam_ref for cameras 1..: [rotvec, t], metres;
  camera 0 is the reference frame
- ``frames_rt_toref``: (Nframes, 6) seed of rt_ref_board: [rotvec, t]
- ``board``: {"width": W, "height": H, "spacing": s}: board point (i, j) (row i, column j) is at
  (j*s, i*s, 0) in the board frame
- ``observations``: (Nobs, H, W, 2) observed pixels; ``indices``: (Nobs, 3) int
  (iframe, icam_intrinsics, icam_extrinsics), sorted by frame then camera, icam_extrinsics = -1 for
  camera 0
- ``check_points``: optional (N, 3) camera-frame points projected with the final intrinsics of every
  camera by ``mrcal.project`` (to let the caller verify that the lens models match)

Output JSON: the optimized ``intrinsics``, ``extrinsics_rt_fromref``, ``frames_rt_toref``;
``rms_mrcal`` (what mrcal reports: sqrt(|x|^2 / Nmeasurements), i.e. per coordinate, in its
weighting, here weight 1 for every point); ``rms_px`` (per-point distance, sqrt(mean(du^2 + dv^2)),
our convention) computed from mrcal's measurement vector and ``rms_px_reprojected`` recomputed with
``mrcal.project`` from the returned state; ``rms_px_seed`` the same at the seed (before solving); ``seconds`` (wall time of mrcal.optimize alone);
``cpu_seconds`` (process CPU time of mrcal.optimize alone); ``cost`` (0.5 |x_board|^2, px^2);
``noutliers``; ``mrcal_version``; ``check_uv`` (Ncam, N, 2) if check_points were given.
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any


def reprojection_rms(problem: dict, intrinsics: Any, extr: Any, frames: Any) -> float:
    """Per-point distance RMS (px) of ``problem``'s observations reprojected with mrcal.project
    from the given state (intrinsics (Ncam, P), rt_cam_ref (Ncam-1, 6), rt_ref_board (K, 6))."""
    import mrcal
    import numpy as np

    board = problem["board"]
    W, H, spacing = int(board["width"]), int(board["height"]), float(board["spacing"])
    uv = np.array(problem["observations"], dtype=float).reshape(-1, H, W, 2)
    ref = mrcal.ref_calibration_object(W, H, spacing)            # (H, W, 3), board frame
    sq = 0.0
    for k, (iframe, icam, iext) in enumerate(problem["indices"]):
        p_ref = mrcal.transform_point_rt(frames[iframe], ref)
        p_cam = p_ref if iext < 0 else mrcal.transform_point_rt(extr[iext], p_ref)
        q = mrcal.project(p_cam, problem["lensmodel"], intrinsics[icam])
        sq += float(np.sum((q - uv[k]) ** 2))
    return float(np.sqrt(sq / (uv.shape[0] * H * W)))


def run(problem: dict) -> dict:
    """Solve ``problem`` (the input JSON as a dict) with mrcal.optimize; returns the output dict."""
    import mrcal
    import numpy as np

    lensmodel = str(problem["lensmodel"])
    intrinsics = np.array(problem["intrinsics"], dtype=float)
    ncam = len(intrinsics)
    extr = np.array(problem.get("extrinsics_rt_fromref") or np.zeros((0, 6)), dtype=float)
    extr = extr.reshape(-1, 6)
    frames = np.array(problem["frames_rt_toref"], dtype=float).reshape(-1, 6)
    board = problem["board"]
    W, H, spacing = int(board["width"]), int(board["height"]), float(board["spacing"])
    uv = np.array(problem["observations"], dtype=float).reshape(-1, H, W, 2)
    indices = np.array(problem["indices"], dtype=np.int32).reshape(-1, 3)
    obs = np.concatenate([uv, np.ones(uv.shape[:-1] + (1,))], axis=-1)   # weight 1 everywhere
    imagersizes = np.array(problem["imagersizes"], dtype=np.int32).reshape(ncam, 2)

    rms_seed = reprojection_rms(problem, intrinsics, extr, frames)
    t0 = time.perf_counter()
    c0 = time.process_time()
    stats = mrcal.optimize(
        intrinsics, extr, frames, None,
        obs, indices,
        None, None,
        lensmodel,
        imagersizes=imagersizes,
        calibration_object_spacing=spacing,
        do_optimize_intrinsics_core=True,
        do_optimize_intrinsics_distortions=True,
        do_optimize_extrinsics=True,
        do_optimize_frames=True,
        do_optimize_calobject_warp=False,
        do_apply_outlier_rejection=False,
        do_apply_regularization=False,
        verbose=False,
    )
    seconds = time.perf_counter() - t0
    cpu_seconds = time.process_time() - c0

    n_points = uv.shape[0] * H * W
    x = np.asarray(stats["x"], dtype=float)
    xb = x[: 2 * n_points]                     # board measurements come first, (q - q_obs)*weight
    rms_px = float(np.sqrt(np.sum(xb * xb) / n_points))

    rms_reproj = reprojection_rms(problem, intrinsics, extr, frames)

    out = {
        "mrcal_version": getattr(mrcal, "__version__", "unknown"),
        "lensmodel": lensmodel,
        "intrinsics": intrinsics.tolist(),
        "extrinsics_rt_fromref": extr.tolist(),
        "frames_rt_toref": frames.tolist(),
        "rms_mrcal": float(stats["rms_reproj_error__pixels"]),
        "rms_px": rms_px,
        "rms_px_reprojected": rms_reproj,
        "rms_px_seed": rms_seed,
        "n_measurements": int(len(x)),
        "n_points": int(n_points),
        "noutliers": int(stats.get("Noutliers", 0)),
        "seconds": seconds,
        "cpu_seconds": cpu_seconds,
        "cost": 0.5 * float(xb @ xb),
    }
    if problem.get("check_points") is not None:
        P = np.array(problem["check_points"], dtype=float).reshape(-1, 3)
        out["check_uv"] = [mrcal.project(P, lensmodel, intrinsics[c]).tolist() for c in range(ncam)]
    return out


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        sys.stderr.write("usage: mrcal_driver.py problem.json solution.json\n")
        return 2
    with open(argv[0]) as f:
        problem = json.load(f)
    out = run(problem)
    tmp = argv[1] + ".tmp"
    with open(tmp, "w") as f:
        json.dump(out, f)
    import os
    os.replace(tmp, argv[1])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
