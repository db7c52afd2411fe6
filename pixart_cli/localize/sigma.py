"""``sigma_mm`` of single-camera points: the predicted RMS horizontal error (solver/locsigma.py)
from the calibration's joint covariance (result.json ``extra.localisation``), relative to the floor
frame (the best x, y, yaw alignment over the seen floor at the point's height removed), plus the
pixel noise of one averaged blink. None when the calibration carries no covariance."""

from __future__ import annotations

from typing import Any

import numpy as np

from pixart_cli.models.points import LocalizedPoint
from pixart_cli.models.result import Result
from pixart_cli.solver import locsigma as ls


def cameras_of(calib: Result) -> tuple[list[ls.LocCamera], np.ndarray, dict[str, Any]] | None:
    """(cameras in the covariance's layout, covariance, the table) or None."""
    loc = (calib.extra or {}).get("localisation")
    if not isinstance(loc, dict) or "covariance" not in loc:
        return None
    by = {c.name: c for c in calib.cameras}
    cams = []
    for entry in loc["cameras"]:
        c = by.get(entry["name"])
        if c is None or c.image_width is None or c.image_height is None:
            return None
        cams.append(ls.LocCamera(c.name, c.model, np.asarray(c.values, dtype=float),
                                 np.asarray(c.T_ref_cam, dtype=float), c.image_width, c.image_height))
    return cams, np.asarray(loc["covariance"], dtype=float), loc


def add_sigmas(points: list[LocalizedPoint], calib: Result, height_m: float) -> None:
    """Set ``sigma_mm`` on every plane point (one camera) in place."""
    got = cameras_of(calib)
    if got is None:
        return
    cams, C, loc = got
    noise = float(loc.get("noise_px", 0.0))

    grid = ls.floor_grid(cams, height_m, 0.05)
    _, M, centre = ls.aligned_jacobians(cams, grid, height_m)
    off = ls.offsets(cams)
    for i, cam in enumerate(cams):
        sel = [p for p in points if p.method == "plane" and p.cameras == [cam.name]]
        if not sel:
            continue
        X = np.array([p.xyz_m for p in sel], dtype=float)
        uv, _ = ls.project(cam, X)
        Jc, Ju = ls.plane_jacobians(cam, uv, height_m)
        J = np.zeros((len(sel), 2, C.shape[0]))
        J[:, :, off[i]:off[i] + cam.n] = Jc
        if loc.get("removed", ["tx"]):   # [] when marked floor points fix x, y, yaw: nothing aligned
            J = ls.align_point_jacobian(J, X[:, :2], M, centre)
        s = ls.sigma_mm(J, C, Ju, noise)
        for p, v in zip(sel, s, strict=True):
            p.sigma_mm = round(float(v), 4) if np.isfinite(v) else None

