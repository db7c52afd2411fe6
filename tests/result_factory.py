"""Results built by hand for the export and report tests: known intrinsics and poses, synthetic
observations. Projection here is independent of pixart_cli.cameras for radtan/pinhole (OpenCV) and
EUCM (the formula of REFERENCE.md section 4); other models use the registry.

Frames: a 4-camera ceiling rig like samples/rig.json (cameras 2.6 m up at the corners of a 1 m square,
looking down, each yawed 90 deg more than the last), boards flat at 0.45 m (some tilted).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from pixart_cli import cameras
from pixart_cli.models.result import Result

WIDTH, HEIGHT = 1024, 768
BOARD = np.array([[0, 0.12, 0], [0, 0, 0], [0.262, 0, 0], [0.262, 0.12, 0]], dtype=float)
BOARD_HEIGHT_M = 0.45

DEFAULT_VALUES: dict[str, list[float]] = {
    "radtan": [1203.5, 1205.25, 515.125, 386.5, -0.061, 0.0123, 0.00042, -0.00031, 0.0021],
    "pinhole": [1203.5, 1205.25, 515.125, 386.5],
    "eucm": [0.6, 1.05, 1210.0, 1212.0, 514.0, 383.0],
}

FISHEYE_VALUES = [612.5, 611.75, 514.25, 385.5, -0.021, 0.0034, -0.00052, 0.00011]
"""A wide kb (Kannala-Brandt / cv2.fisheye) camera, ~80 deg horizontal field of view, for
``make_result(..., values={"kb": FISHEYE_VALUES})``."""

# T_ref_cam rotation vectors of the sample rig (camera z down, yaw 0, 90, 180, 270 deg)
POSES = [([0.0, 0.0, 2.6], [0.0, -np.pi, 0.0]),
         ([1.0, 0.0, 2.62], [2.2214, -2.2214, 0.0]),
         ([1.0, 1.0, 2.58], [np.pi, 0.0, 0.0]),
         ([0.0, 1.0, 2.61], [2.2214, 2.2214, 0.0])]


def transform(R: np.ndarray, t: Sequence[float]) -> np.ndarray:
    """4x4 from rotation (3, 3) and translation (3,)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def project(model: str, values: Sequence[float], X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points (N, 3) -> pixels (N, 2), valid mask (N,)."""
    X = np.asarray(X, dtype=float)
    v = np.asarray(values, dtype=float)
    if model in ("radtan", "pinhole"):
        fx, fy, cx, cy = v[:4]
        dist = np.zeros(5) if model == "pinhole" else v[[4, 5, 6, 7, 8]]
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        uv, _ = cv2.projectPoints(X.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, dist)
        return uv.reshape(-1, 2), X[:, 2] > 1e-9
    if model == "eucm":
        alpha, beta, fu, fv, u0, v0 = v
        x, y, z = X.T
        d = alpha * np.sqrt(beta * (x * x + y * y) + z * z) + (1 - alpha) * z
        ok = d > 0
        d = np.where(ok, d, 1.0)
        return np.stack([fu * x / d + u0, fv * y / d + v0], axis=1), ok
    uv, ok = cameras.get(model).project(v, X)
    return uv, ok


def camera_values(model: str) -> list[float]:
    if model in DEFAULT_VALUES:
        return list(DEFAULT_VALUES[model])
    m = cameras.get(model)
    return [float(x) for x in m.from_pinhole(*DEFAULT_VALUES["pinhole"])]


def board_poses(n: int, rng: np.random.Generator, tilted: float = 0.3) -> list[np.ndarray]:
    """``n`` T_ref_board (4, 4): flat at 0.45 m over the rig (a fraction ``tilted`` tilted by hand)."""
    out = []
    for _ in range(n):
        yaw = rng.uniform(-np.pi, np.pi)
        R = Rotation.from_euler("z", yaw).as_matrix()
        if rng.uniform() < tilted:
            R = Rotation.from_rotvec(rng.normal(0, 0.25, 3) * [1, 1, 0]).as_matrix() @ R
        t = [rng.uniform(-0.2, 1.1), rng.uniform(-0.2, 1.1), BOARD_HEIGHT_M + rng.uniform(0, 0.1) * 0]
        out.append(transform(R, t))
    return out


def make_result(models: Sequence[str] = ("radtan",) * 4, n_presses: int = 30, seed: int = 0,
                noise_px: float = 0.2, status: str = "accepted", with_job: bool = True,
                with_residuals: bool = True, camera_ids: Sequence[int] | None = None,
                values: dict[str, list[float]] | None = None) -> Result:
    """A Result for ``len(models)`` cameras (up to 4 at the sample poses, more on a grid).

    ``values`` overrides the intrinsics of a model (model name -> values) for every camera of it.
    """
    rng = np.random.default_rng(seed)
    boards = board_poses(n_presses, rng)
    cams: list[dict[str, Any]] = []
    residuals: list[dict[str, Any]] = []
    for i, model in enumerate(models):
        name = f"cam{i:02d}"
        if i < len(POSES):
            t, rv = POSES[i]
        else:
            t, rv = [0.5 * (i % 3), 0.5 * (i // 3), 2.6], [0.0, -np.pi, 0.0]
        T = transform(Rotation.from_rotvec(rv).as_matrix(), t)
        T_cam_ref = np.linalg.inv(T)
        cam_values = (values or {}).get(model)
        intrinsics = list(cam_values) if cam_values is not None else camera_values(model)
        err: list[float] = []
        presses = set()
        for k, Tb in enumerate(boards):
            Xr = BOARD @ Tb[:3, :3].T + Tb[:3, 3]
            Xc = Xr @ T_cam_ref[:3, :3].T + T_cam_ref[:3, 3]
            uv, ok = project(model, intrinsics, Xc)
            inside = ok & (uv[:, 0] >= 0) & (uv[:, 0] <= WIDTH - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= HEIGHT - 1)
            if not inside.all():
                continue
            presses.add(k)
            noise = rng.normal(0, noise_px, (len(BOARD), 2))
            for p in range(len(BOARD)):
                residuals.append({"press": k, "camera": name, "point": p,
                                  "u": float(uv[p, 0] + noise[p, 0]), "v": float(uv[p, 1] + noise[p, 1]),
                                  "du": float(noise[p, 0]), "dv": float(noise[p, 1]),
                                  "outlier": False})
                err.append(float(noise[p] @ noise[p]))
        params = list(cameras.MODELS[model].params)
        sigma: list[float | None] = [abs(x) * 0.01 + 0.1 for x in intrinsics]
        if model == "eucm":
            sigma[1] = None
        cams.append({
            "name": name, "camera_id": (camera_ids[i] if camera_ids else i), "model": model,
            "params": params, "values": intrinsics, "sigma": sigma, "fixed": [],
            "image_width": WIDTH, "image_height": HEIGHT, "T_ref_cam": T.tolist(),
            "position_sigma_m": [0.01, 0.012, 0.03], "rotation_sigma_rad": [0.002, 0.002, 0.001],
            "rms_px": float(np.sqrt(np.mean(err))) if err else None,
            "n_observations": len(presses), "n_points": len(err), "n_outliers": 0,
        })
    all_err = [r["du"] ** 2 + r["dv"] ** 2 for r in residuals]
    rms = float(np.sqrt(np.mean(all_err))) if all_err else None
    gate = {"name": "max_rms_px", "value": rms, "threshold": 1.0, "passed": status == "accepted"}
    verdict: dict[str, Any] = {"status": status, "gates": [gate],
                               "failed": [] if status == "accepted" else ["max_rms_px"],
                               "reason": None if status == "accepted" else "rms above 1.0 px"}
    job = None
    if with_job:
        job = {"transformations": [{"name": "T_ref_board", "global": False, "constant": False,
                                    "prior": False}]
               + [{"name": f"T_ref_{c['name']}", "global": True, "constant": False, "prior": True,
                   "value": [0.0] * 6} for c in cams],
               "cameras": [{"name": c["name"], "type": c["model"], "constant": False,
                            "value": [0.0] * len(c["values"])} for c in cams],
               "data": [{"type": "ir_data", "camera": c["name"], "image_width": WIDTH,
                         "image_height": HEIGHT, "data_file": "job_data.json",
                         "transform_chain": [{"name": f"T_ref_{c['name']}", "direct": False},
                                             {"name": "T_ref_board", "direct": True}]}
                        for c in cams]}
    data = {
        "schema_version": "pixart.result/1",
        "reference_frame": "rig frame, anchored by the pose priors",
        "rms_px": rms, "n_points": len(residuals), "verdict": verdict,
        "warnings": [{"code": "alpha_beta_unobservable",
                      "message": "alpha and beta are nearly inseparable at this field of view",
                      "advice": "fix beta at 1.0 or add tilted board poses near the image border",
                      "cameras": [c["name"] for c in cams]}],
        "cameras": cams,
        "board_poses": [{"press": k, "T_ref_board": Tb.tolist(), "session": "s1"}
                        for k, Tb in enumerate(boards)],
        "residuals": residuals if with_residuals else None,
        "worst_residuals": sorted(residuals, key=lambda r: -(r["du"] ** 2 + r["dv"] ** 2))[:5],
        "correlations": [{"a": "cam00.fu", "b": "cam00.fv", "r": 0.97}],
        "convergence": {"success": True, "status": "converged", "message": "ok", "iterations": 12,
                        "initial_cost": 1e4, "final_cost": 12.0, "seconds": 0.3},
        "provenance": {"tool_version": "0.1.0", "argv": ["pixart", "solve"],
                       "created_utc": "2026-12-14T00:00:00Z"},
        "job": job,
    }
    return Result.model_validate(data)
