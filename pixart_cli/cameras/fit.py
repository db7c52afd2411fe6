"""Lens-model conversion by fitting: the consumer's model fitted to the calibrated one over the image.

A consumer that cannot represent the calibrated model (an EUCM camera in a plumb_bob camera_info
file) gets the parameters of its own model that reproduce the calibrated projection best, as mrcal's
lens-model conversion does: pixels on a grid over the image are unprojected to rays with the source
model, and the target model's parameters are fitted by least squares on the pixel error of those
same rays projected through the target. The fit's quality is then measured on a denser grid (that
includes the image border, where errors peak) and reported as RMS and worst error in pixels.

Pixels follow docs/conventions.md: the centre of the top-left pixel is (0, 0), so the grid spans
``[0, width - 1] x [0, height - 1]``.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from pixart_cli import cameras

log = logging.getLogger(__name__)

FISHEYE_SOURCE = "kb"
"""The model OpenCV's ``cv2.fisheye`` and ROS's ``equidistant`` camera_info represent exactly:
Kannala-Brandt ``[fx, fy, cx, cy, k1, k2, k3, k4]`` (same parameters, same order of k)."""

FIT_GRID = (33, 25)
"""Fit grid, points along u and v (~32 px spacing on a 1024 x 768 image)."""
CHECK_GRID = (129, 97)
"""Grid the reported errors are measured on (8 px spacing on 1024 x 768; includes the border)."""


@dataclass
class FitReport:
    """How well a target model reproduces the source model over the image (pixels)."""

    camera: str
    source_model: str
    source_values: list[float]
    target_model: str
    target_values: list[float]
    image_width: int
    image_height: int
    rms_px: float
    max_px: float
    n_fit_points: int
    n_check_points: int
    n_invalid: int
    success: bool
    message: str

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (written as ``<camera>.fit.json``)."""
        data = asdict(self)
        data["method"] = (
            "source rays from unprojecting a pixel grid; target parameters by least squares on "
            "the pixel error of the same rays; errors on a denser grid including the border"
        )
        return data


def grid(width: int, height: int, shape: tuple[int, int]) -> np.ndarray:
    """Pixel grid (N, 2) over pixel centres [0, width-1] x [0, height-1], ``shape`` = (nu, nv)."""
    us = np.linspace(0.0, width - 1.0, shape[0])
    vs = np.linspace(0.0, height - 1.0, shape[1])
    uu, vv = np.meshgrid(us, vs)
    return np.stack([uu.ravel(), vv.ravel()], axis=1)


def exact_values(source: str, values: list[float], target: str) -> list[float] | None:
    """Target parameters that represent the source model exactly, or None when only a fit can.

    Exact cases: same model; pinhole in radtan (zero distortion); radtan with zero distortion in
    pinhole.
    """
    if source == target:
        return list(values)
    if source == "pinhole" and target == "radtan":
        return list(values) + [0.0] * 5
    if source == "radtan" and target == "pinhole" and not any(values[4:]):
        return list(values[:4])
    return None


def _errors(target_model: Any, params: np.ndarray, rays: np.ndarray, uv: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    proj, ok = target_model.project(params, rays)
    err = np.linalg.norm(proj - uv, axis=1)
    return err, ok


MAX_EVALUATIONS = 2000
TOL = 1e-15   # relative cost decrease and relative step at which the fit is converged


def least_squares(residual: Any, jacobian: Any, x0: np.ndarray) -> tuple[np.ndarray, bool, str]:
    """Levenberg-Marquardt for the small dense fit (a few thousand residuals, <= 9 parameters):
    columns scaled by their norms (scale invariance, as MINPACK's ``x_scale="jac"``), each damped
    step solved by least squares on the augmented system ``[J; sqrt(lam) I] h = [-r; 0]`` (QR, no
    squared condition number: radtan's k1-k3 are strongly correlated), the damping updated by the
    gain ratio (Nielsen's rule: times max(1/3, 1 - (2 rho - 1)^3) after a step that lowers the cost,
    times 2, 4, 8, ... after one that does not). Converged when the cost falls by less than TOL of
    itself, the step is below TOL of the parameters, or the cost is 0. Returns (parameters,
    converged, message). (Replaces scipy.optimize.least_squares: importing scipy.optimize cost
    ~0.45 s of CPU, a third of an export; tests/test_export_misc.py compares the two.)"""
    x = np.asarray(x0, dtype=float).copy()
    r = residual(x)
    cost = float(r @ r)
    if not np.isfinite(cost):
        return x, False, "the start's residuals are not finite"
    lam, nu, n_eval = 1e-3, 2.0, 1
    zeros = np.zeros(len(x))
    eye = np.eye(len(x))
    while n_eval < MAX_EVALUATIONS:
        if cost == 0.0:
            return x, True, "zero residuals"
        J = jacobian(x)
        scale = np.sqrt(np.sum(J * J, axis=0))
        scale = np.where(scale > 0, scale, 1.0)
        Js = J / scale
        while n_eval < MAX_EVALUATIONS:
            hs = np.linalg.lstsq(np.vstack([Js, np.sqrt(lam) * eye]), np.concatenate([-r, zeros]),
                                 rcond=None)[0]
            h = hs / scale
            x_new = x + h
            r_new = residual(x_new)
            n_eval += 1
            new = float(r_new @ r_new)
            if np.isfinite(new) and new < cost:
                lin = r + Js @ hs
                pred = cost - float(lin @ lin)
                rho = (cost - new) / pred if pred > 0 else 0.0
                small_step = float(np.linalg.norm(h)) <= TOL * (float(np.linalg.norm(x)) + TOL)
                small_drop = cost - new <= TOL * cost
                x, r, cost = x_new, r_new, new
                lam = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 1e-20)
                nu = 2.0
                if small_step or small_drop:
                    return x, True, "converged: relative cost decrease or step below 1e-15"
                break
            lam *= nu
            nu *= 2.0
            if lam > 1e20:   # no step lowers the cost: the minimum to rounding
                return x, True, "converged: no step lowers the cost (the minimum to rounding)"
    return x, False, f"not converged after {MAX_EVALUATIONS} evaluations"


def fit(camera: str, source: str, values: list[float], target: str, width: int, height: int
        ) -> FitReport:
    """Fit model ``target`` to camera ``source`` with ``values`` over a ``width`` x ``height`` image.

    Returns the report with the fitted parameters (``target_values``) and the RMS / worst pixel
    error on the check grid. Pixels the source cannot unproject are left out and counted.
    """
    src = cameras.get(source)
    tgt = cameras.get(target)
    v = np.asarray(values, dtype=float)
    uv_fit = grid(width, height, FIT_GRID)
    rays, ok = src.unproject(v, uv_fit)
    n_invalid = int((~ok).sum())
    rays, uv_fit = rays[ok], uv_fit[ok]
    x0 = np.asarray(tgt.from_pinhole(*src.pinhole(v)), dtype=float)
    n_par = len(x0)

    def residual(p: np.ndarray) -> np.ndarray:
        proj, _ = tgt.project(p, rays)
        out: np.ndarray = (proj - uv_fit).ravel()
        return out

    def jacobian(p: np.ndarray) -> np.ndarray:
        _, _, _, jp = tgt.project_jacobian(p, rays)
        out: np.ndarray = jp.reshape(-1, n_par)
        return out

    params, converged, message = least_squares(residual, jacobian, x0)
    uv_chk = grid(width, height, CHECK_GRID)
    rays_chk, ok_chk = src.unproject(v, uv_chk)
    err, ok_t = _errors(tgt, params, rays_chk[ok_chk], uv_chk[ok_chk])
    n_invalid += int((~ok_chk).sum())
    bad_target = int((~ok_t).sum())
    success = converged and bad_target == 0 and err.size > 0
    if bad_target:
        message += f"; {bad_target} check rays cannot be projected by {target}"
    rms = float(np.sqrt(np.mean(err[ok_t] ** 2))) if ok_t.any() else float("inf")
    worst = float(err[ok_t].max()) if ok_t.any() else float("inf")
    log.info("%s: %s fitted to %s: rms %.4g px, worst %.4g px", camera, target, source, rms, worst)
    return FitReport(
        camera=camera, source_model=source, source_values=[float(x) for x in v],
        target_model=target, target_values=[float(x) for x in params],
        image_width=int(width), image_height=int(height), rms_px=rms, max_px=worst,
        n_fit_points=int(len(uv_fit)), n_check_points=int(ok_chk.sum()), n_invalid=n_invalid,
        success=success, message=message,
    )
