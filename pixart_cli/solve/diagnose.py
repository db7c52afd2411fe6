"""What the data cannot determine: weak directions, correlations and plain-language warnings.

Inputs are a :class:`~pixart_cli.solver.Solution` and the parameter names of its covariance
(``cam.param`` for intrinsics, ``pose:name.tx`` ... for global poses, perturbation ``t <- t + dt``,
``R <- Exp(dr) R`` in the output frame).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from pixart_cli.models.result import Correlation, Warning_
from pixart_cli.solver import Problem, Solution

log = logging.getLogger(__name__)

CORR_LIMIT = 0.95
MAX_CORRELATIONS = 60
FLAT_TILT_DEG = 12.0   # a board pose within this of facing the camera counts as "flat"

REGIONS = (("top-left", "top", "top-right"), ("left", "centre", "right"),
           ("bottom-left", "bottom", "bottom-right"))


def index_of(sol: Solution) -> dict[str, int]:
    """Parameter name -> covariance row."""
    return {n: i for i, n in enumerate(sol.param_names)}


def sigmas(sol: Solution) -> np.ndarray:
    """sqrt(diag(covariance)), nan where the covariance is not finite or not positive."""
    cov = np.asarray(sol.covariance, dtype=float)
    if cov.size == 0:
        return np.zeros(0)
    d = np.diag(cov).copy()
    d[~np.isfinite(d) | (d < 0)] = np.nan
    return np.sqrt(d)


def correlations(sol: Solution) -> list[Correlation]:
    """Pairs of parameters with |r| > 0.95, strongest first (at most MAX_CORRELATIONS)."""
    cov = np.asarray(sol.covariance, dtype=float)
    if cov.size == 0:
        return []
    s = sigmas(sol)
    ok = np.isfinite(s) & (s > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        R = cov / np.outer(s, s)
    iu = np.triu_indices(len(s), 1)
    r = R[iu]
    sel = ok[iu[0]] & ok[iu[1]] & np.isfinite(r) & (np.abs(r) > CORR_LIMIT)
    order = np.argsort(-np.abs(r[sel]))[:MAX_CORRELATIONS]
    a, b, rv = iu[0][sel][order], iu[1][sel][order], r[sel][order]
    return [Correlation(a=sol.param_names[i], b=sol.param_names[j], r=round(float(x), 4))
            for i, j, x in zip(a, b, rv, strict=True)]


def corr(sol: Solution, idx: dict[str, int], a: str, b: str) -> float | None:
    """Correlation of two named parameters (None when either is not free)."""
    if a not in idx or b not in idx:
        return None
    cov = sol.covariance
    i, j = idx[a], idx[b]
    den = np.sqrt(cov[i, i] * cov[j, j])
    return float(cov[i, j] / den) if den > 0 and np.isfinite(den) else None


ALPHA_ZERO = 1e-3   # an EUCM alpha below this is a pinhole: beta has no effect


def alpha_beta(problem: Problem, sol: Solution) -> list[tuple[int, str]]:
    """EUCM cameras whose beta must be fixed: (camera index, reason 'alpha_zero' | 'alpha_beta')."""
    idx = index_of(sol)
    weak = [{n for n, c in w.components[:3] if abs(c) > 0.2} for w in sol.weak_directions]
    out = []
    for k, cam in enumerate(problem.cameras):
        if cam.model != "eucm" or cam.fixed[1]:
            continue
        a_name, b_name = f"{cam.name}.alpha", f"{cam.name}.beta"
        if cam.values[0] < ALPHA_ZERO:
            out.append((k, "alpha_zero"))
            continue
        if cam.fixed[0]:
            continue
        r = corr(sol, idx, a_name, b_name)
        in_weak = any(a_name in w and b_name in w for w in weak)
        if in_weak or (r is not None and abs(r) > CORR_LIMIT):
            out.append((k, "alpha_beta"))
    return out


def board_tilts(problem: Problem, cam: int) -> tuple[np.ndarray, np.ndarray]:
    """Per observation of camera ``cam`` (frames of its blocks): tilt of the board normal from the
    optical axis, deg, and the board centre's pixel (N,2). All frames of a block at once."""
    from pixart_cli import cameras, geometry

    tilts, centres = [], []
    model = cameras.get(problem.cameras[cam].model)
    for blk in problem.blocks:
        if blk.camera != cam or not len(blk.frame):
            continue
        frames, inv = np.unique(blk.frame, return_inverse=True)
        T = np.broadcast_to(np.eye(4), (len(frames), 4, 4))
        for link in blk.chain:
            Ti = (problem.sequences[link.index].T[frames] if link.kind == "seq"
                  else problem.poses[link.index].T)
            T = T @ (Ti if link.direct else geometry.invert(Ti))
        tilts.append(np.degrees(np.arccos(np.minimum(1.0, np.abs(T[:, 2, 2])))))
        n = np.bincount(inv.ravel(), minlength=len(frames)).astype(float)
        mean = np.stack([np.bincount(inv.ravel(), weights=blk.X[:, j], minlength=len(frames))
                         for j in range(3)], axis=1) / n[:, None]
        c = np.einsum("fij,fj->fi", T[:, :3, :3], mean) + T[:, :3, 3]
        uv, _ = model.project(problem.cameras[cam].values, c)
        centres.append(uv)
    if not tilts:
        return np.zeros(0), np.zeros((0, 2))
    return np.concatenate(tilts), np.concatenate(centres).reshape(-1, 2)


def missing_regions(centres: np.ndarray, tilts: np.ndarray, width: int | None,
                    height: int | None) -> list[str]:
    """Named image regions (3x3) without a tilted board pose."""
    if not width or not height:
        return []
    have = set()
    for (u, v), t in zip(centres, tilts, strict=True):
        if t > FLAT_TILT_DEG:
            i = min(2, max(0, int(3 * v / height)))
            j = min(2, max(0, int(3 * u / width)))
            have.add(REGIONS[i][j])
    return [r for row in REGIONS for r in row if r not in have]


def focal_height(problem: Problem, sol: Solution, pose_of: dict[int, str],
                 sizes: dict[int, tuple[int | None, int | None]]) -> list[Warning_]:
    """Focal length versus camera distance: every board pose faces the camera, or fu correlates
    with the camera position along its optical axis."""
    idx = index_of(sol)
    out = []
    for k, cam in enumerate(problem.cameras):
        names = [p for p in ("fu", "fx") if f"{cam.name}.{p}" in idx]
        if not names:
            continue
        tilts, centres = board_tilts(problem, k)
        if not len(tilts):
            continue
        flat = float(np.mean(tilts < FLAT_TILT_DEG))
        rs = []
        pose = pose_of.get(k)
        if pose is not None:
            for comp in ("tx", "ty", "tz"):
                r = corr(sol, idx, f"{cam.name}.{names[0]}", f"pose:{pose}.{comp}")
                if r is not None:
                    rs.append(abs(r))
        worst_r = max(rs) if rs else 0.0
        if flat > 0.9 or worst_r > 0.9:
            regions = missing_regions(centres, tilts, *sizes.get(k, (None, None)))
            where = (f" (no tilted pose yet in the {', '.join(regions[:5])} of the image)"
                     if regions else "")
            out.append(Warning_(
                code="focal_height_entangled",
                message=(f"{cam.name}: focal length and camera distance trade off: "
                         f"{100 * flat:.0f} % of the board poses face the camera within "
                         f"{FLAT_TILT_DEG:g} deg (|r| focal vs position {worst_r:.2f})"),
                advice=("give measured camera heights as pose priors (pose_guess sigma_m per axis), "
                        f"add board poses tilted by 20-40 deg{where}, or fix the intrinsics from a "
                        "bench calibration (values_sigma or fixed)"),
                cameras=[cam.name]))
    return out


def weak_warnings(sol: Solution, explained: set[str]) -> list[Warning_]:
    """Weak directions not already explained by a specific warning."""
    out = []
    for w in sol.weak_directions:
        if w.level != "unobservable":
            continue
        comps = [(n, c) for n, c in w.components if abs(c) > 0.2][:4]
        names = {n for n, _ in comps}
        if not comps or names & explained:
            continue
        cams = sorted({n.split(".")[0].removeprefix("pose:") for n, _ in comps})
        text = " + ".join(f"{c:+.2f} {n}" for n, c in comps)
        out.append(Warning_(code="weak_direction",
                            message=f"the data barely determine the combination {text} "
                                    f"(information ratio {w.ratio:.1e}, {w.level})",
                            advice="add priors or fix one of these parameters, or add varied board poses",
                            cameras=cams))
    return out


def alpha_beta_warning(cam: str, reason: str, alpha: float, beta: float,
                       sigma_ab: float | None) -> tuple[Warning_, dict[str, Any]]:
    """The warning and the determined combination for a camera whose beta was fixed."""
    if reason == "alpha_zero":
        w = Warning_(code="beta_unobservable",
                     message=f"{cam}: alpha reached its bound 0, where beta has no effect: alpha "
                             f"was held at 0 and beta at {beta:.4g} (their sigmas are null)",
                     advice="the lens is a pinhole at this precision; a bench calibration with image-corner "
                            "views would measure a small alpha",
                     cameras=[cam])
        return w, {"camera": cam, "name": "alpha", "value": alpha, "sigma": None}
    w = Warning_(code="alpha_beta_unobservable",
                 message=f"{cam}: at this field of view only alpha*beta = {alpha * beta:.4g} is "
                         f"determined; beta was held at {beta:.4g} and alpha re-solved",
                 advice="use alpha*beta, not alpha and beta apart; bench images near the image "
                        "corners would separate them",
                 cameras=[cam])
    return w, {"camera": cam, "name": "alpha*beta", "value": alpha * beta, "sigma": sigma_ab}
