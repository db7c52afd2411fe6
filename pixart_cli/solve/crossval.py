"""``--cross-validate``: solve two disjoint halves of the presses (even / odd frame indices) and
report how far the two calibrations disagree: camera positions (mm) and the projection difference
over a grid on each image (px), next to the disagreement PREDICTED by the halves' own reported
uncertainty (sqrt(sigma_A^2 + sigma_B^2), from their relative pose covariances and intrinsics, see
solve/relative.py) and the ratio measured / predicted: mrcal's check of whether the reported
uncertainty is real (a ratio near 1; well above 1 means the sigmas are too optimistic).

The projection difference at a pixel: unproject with half A's intrinsics, place the point at the
camera's median board distance, carry it through half A's pose into the reference frame and half
B's pose into the camera, project with half B's intrinsics.
"""

from __future__ import annotations

import copy
import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from pixart_cli import cameras, geometry
from pixart_cli.solve.build import Mapping
from pixart_cli.solve.consensus import mean_transform
from pixart_cli.solve.handle import default_options
from pixart_cli.solve.jobio import ParsedJob
from pixart_cli.solve.poses import camera_poses, relative
from pixart_cli.solve.relative import RelativePoses, rigid_fit
from pixart_cli.solver import Problem, Solution, SolveOptions, solve

log = logging.getLogger(__name__)

GRID = (9, 7)


def _half(problem: Problem, mp: Mapping, parity: int) -> tuple[Problem, Mapping]:
    p = copy.deepcopy(problem)
    blocks, bmap, rows = [], [], []
    for bi, blk in enumerate(p.blocks):
        keep = np.flatnonzero(blk.frame % 2 == parity)
        if not len(keep):
            continue
        for attr in ("frame", "point", "X", "uv", "sigma"):
            setattr(blk, attr, np.asarray(getattr(blk, attr))[keep])
        blocks.append(blk)
        bmap.append(mp.block[bi])
        rows.append(mp.rows[bi][keep])
    p.blocks = blocks
    return p, Mapping(mp.cam, mp.pose, mp.seq, bmap, rows)


def compare_halves(pj: ParsedJob, sol: Solution, mp: Mapping, options: SolveOptions | None) -> dict[str, Any]:
    """Per camera: measured position difference (mm) and RMS / max projection difference (px) of
    the two halves, next to the difference their own reported uncertainty predicts and the ratio
    measured / predicted (about 1 when the reported uncertainty is real)."""
    (sa, ma), (sb, mb) = (_solve_half(sol.problem, mp, parity, options) for parity in (0, 1))
    pa, pb = camera_poses(pj, sa.problem, ma), camera_poses(pj, sb.problem, mb)
    ra, rb = _relative_pair(pj, sa, sb, pa, pb)
    G, how = _alignment(pa, pb, ra, rb)
    pb = {k: (G @ v[0], v[1]) for k, v in pb.items()}
    out: dict[str, Any] = {"split": "even / odd press index", "cameras": [],
                           "converged": [bool(sa.success), bool(sb.success)],
                           "alignment": how, "alignment_T": G.tolist(),
                           "predicted": "sqrt(sigma_A^2 + sigma_B^2) from each half's own relative "
                                        "covariance: the RMS disagreement expected if the reported "
                                        "uncertainty is real; ratio = measured / predicted"}
    i_a = {k: i for i, k in enumerate(ra.cams)} if ra is not None else {}
    i_b = {k: i for i, k in enumerate(rb.cams)} if rb is not None else {}
    for k, pk in sorted(mp.cam.items()):
        if k in pa and k in pb:
            halves = _Halves(sa, sb, ra, rb, i_a.get(k), i_b.get(k))
            out["cameras"].append(_camera_entry(pj, sol, k, pk, pa[k][0], pb[k][0], halves))
    for kind, meas, pred in (("position_ratio", "position_difference_mm", "position_difference_predicted_mm"),
                             ("projection_ratio", "projection_rms_px", "projection_predicted_rms_px")):
        pairs = [(e[meas], e[pred]) for e in out["cameras"] if e.get(pred) and e.get(meas) is not None]
        out[kind] = _pooled([m for m, _ in pairs], [p for _, p in pairs])
    log.info("cross-validation: measured / predicted disagreement, positions %s, projections %s",
             out["position_ratio"], out["projection_ratio"])
    return out


@dataclass
class _Halves:
    """The two halves' solutions, relative pose covariances and this camera's index in each."""

    sa: Solution
    sb: Solution
    ra: RelativePoses | None
    rb: RelativePoses | None
    ia: int | None
    ib: int | None


def _solve_half(problem: Problem, mp: Mapping, parity: int, options: SolveOptions | None
                ) -> tuple[Solution, Mapping]:
    """The even (0) or odd (1) presses solved alone, from the full solution's values."""
    p, m = _half(problem, mp, parity)
    return solve(p, options or default_options()), m


def _relative_pair(pj: ParsedJob, sa: Solution, sb: Solution, pa: dict, pb: dict
                   ) -> tuple[RelativePoses | None, RelativePoses | None]:
    """Both halves' relative pose covariances with ONE projection: over the cameras both give a
    covariance for, at half A's positions, so that the difference after aligning B to A has
    covariance rel_A + rel_B. (None, None) with fewer than two such cameras."""
    ra, rb = relative(pj, sa, pa), relative(pj, sb, pb)
    common = set(ra.cams) & set(rb.cams) if ra is not None and rb is not None else set()
    if len(common) < 2:
        return None, None
    ra = relative(pj, sa, pa, only=common)
    assert ra is not None
    return ra, relative(pj, sb, pb, p_ref=ra.p, ell=ra.ell, only=common)


def _alignment(pa: dict, pb: dict, ra: RelativePoses | None, rb: RelativePoses | None
               ) -> tuple[np.ndarray, str]:
    """The rigid motion G (4, 4) bringing half B's frame onto half A's (their gauges differ), and how."""
    common = sorted(pa.keys() & pb.keys())
    if ra is not None and rb is not None:
        G = rigid_fit(rb.p, rb.R, ra.p, ra.R, ra.ell, ra.removed)
        return G, (f"half B's camera poses rigidly aligned to half A's over {', '.join(ra.names)} "
                   f"(removed motions {' '.join(ra.removed)}, metric length {ra.ell:.3f} m), the "
                   "alignment of the relative pose covariance")
    if len(common) >= 2:
        G = mean_transform([pa[k][0] @ geometry.invert(pb[k][0]) for k in common])
        return G, "half B's camera poses rigidly aligned to half A's (mean offset; no pose covariance)"
    return np.eye(4), "not aligned (fewer than two cameras in both halves)"


def _camera_entry(pj: ParsedJob, sol: Solution, k: int, pk: int, TA: np.ndarray, TB: np.ndarray,
                  h: _Halves) -> dict[str, Any]:
    """One camera's disagreement: position (mm) and projections over a grid of its image at the
    median board depth (px), measured and predicted from the halves' covariances."""
    dpos = float(np.linalg.norm(TA[:3, 3] - TB[:3, 3]) * 1000.0)
    ca, cb = h.sa.problem.cameras[pk], h.sb.problem.cameras[pk]
    model = cameras.get(ca.model)
    w = pj.cams[k].width or int(round(2 * model.pinhole(ca.values)[2] + 1))
    hgt = pj.cams[k].height or int(round(2 * model.pinhole(ca.values)[3] + 1))
    gu, gv = np.meshgrid(np.linspace(0, w - 1, GRID[0]), np.linspace(0, hgt - 1, GRID[1]))
    uv = np.stack([gu.ravel(), gv.ravel()], axis=1)
    rays, ok = model.unproject(ca.values, uv)
    depth = _median_depth(sol.problem, pk)
    X = rays * (depth / np.maximum(rays[:, 2:3], 1e-9))
    uvb, okb = model.project(cb.values, geometry.transform(geometry.invert(TB) @ TA, X))
    good = ok & okb & (rays[:, 2] > 1e-6)
    d = np.linalg.norm(uvb - uv, axis=1)[good]
    entry: dict[str, Any] = {
        "camera": pj.cams[k].name, "position_difference_mm": round(dpos, 3),
        "position_difference_predicted_mm": None, "position_ratio": None,
        "projection_rms_px": float(np.sqrt(np.mean(d ** 2))) if len(d) else None,
        "projection_max_px": float(d.max()) if len(d) else None,
        "projection_predicted_rms_px": None, "projection_ratio": None,
        "depth_m": round(depth, 4), "values_a": [float(v) for v in ca.values],
        "values_b": [float(v) for v in cb.values]}
    if h.ra is None or h.rb is None or h.ia is None or h.ib is None:
        return entry
    Ba, Bb = h.ra.block(h.ia), h.rb.block(h.ib)
    pred = float(np.sqrt(max(np.trace(Ba[:3, :3]) + np.trace(Bb[:3, :3]), 0.0)) * 1000.0)
    entry["position_difference_predicted_mm"] = round(pred, 3)
    if pred > 0:
        entry["position_ratio"] = round(dpos / pred, 3)
    pj_rms = _projection_predicted(h.sa, h.sb, h.ra, h.rb, h.ia, h.ib, ca, TA,
                                   geometry.transform(TA, X[good]))
    if pj_rms is not None and entry["projection_rms_px"] is not None:
        entry["projection_predicted_rms_px"] = pj_rms
        if pj_rms > 0:
            entry["projection_ratio"] = round(entry["projection_rms_px"] / pj_rms, 3)
    return entry


def _pooled(meas: list[float], pred: list[float]) -> float | None:
    """sqrt(sum measured^2 / sum predicted^2) over the cameras (None without any)."""
    if not meas or sum(p * p for p in pred) <= 0:
        return None
    return round(float(np.sqrt(np.sum(np.square(meas)) / np.sum(np.square(pred)))), 3)


def _projection_predicted(sa: Solution, sb: Solution, ra: RelativePoses, rb: RelativePoses,
                          ia: int, ib: int, cam: Any, T: np.ndarray, Xr: np.ndarray) -> float | None:
    """Predicted RMS (px) over the points ``Xr`` (M, 3, reference frame) of the difference of the
    two halves' projections: per point sqrt(trace(J (C_A + C_B) J^T)), J = d uv / d [free
    intrinsics, relative pose] of this camera (central differences), C_X the joint covariance of
    the camera's free intrinsics and relative pose in half X. None when a covariance is missing."""
    params = cameras.info(cam.model).params
    free = [p for j, p in enumerate(params) if not bool(np.asarray(cam.fixed)[j])]
    na = {n: i for i, n in enumerate(sa.param_names)}
    nb = {n: i for i, n in enumerate(sb.param_names)}
    keys = [f"{cam.name}.{p}" for p in free]
    if any(key not in na or key not in nb for key in keys) or not len(Xr):
        return None
    C = (ra.with_intrinsics(sa, [na[key] for key in keys], ia)
         + rb.with_intrinsics(sb, [nb[key] for key in keys], ib))
    if not np.all(np.isfinite(C)):
        return None
    model = cameras.get(cam.model)
    vals = np.asarray(cam.values, dtype=float)
    jfree = [params.index(p) for p in free]

    def proj(dv: np.ndarray, dpose: np.ndarray) -> np.ndarray:
        v = vals.copy()
        v[jfree] += dv
        Tp = T.copy()
        Tp[:3, :3] = geometry.rotvec_to_matrix(dpose[3:]) @ T[:3, :3]
        Tp[:3, 3] = T[:3, 3] + dpose[:3]
        uv, _ = model.project(v, geometry.transform(geometry.invert(Tp), Xr))
        return np.asarray(uv, dtype=float)

    nfree = len(jfree)
    J = np.zeros((len(Xr), 2, nfree + 6))
    for j in range(nfree + 6):
        e = np.zeros(nfree + 6)
        e[j] = 1e-6 * max(abs(vals[jfree[j]]), 1.0) if j < nfree else 1e-6
        J[:, :, j] = (proj(e[:nfree], e[nfree:]) - proj(-e[:nfree], -e[nfree:])) / (2 * e[j])
    var = np.einsum("mik,kl,mil->m", J, C, J)
    return float(np.sqrt(max(float(np.mean(var)), 0.0)))


def _median_depth(problem: Problem, cam: int) -> float:
    zs = []
    for blk in problem.blocks:
        if blk.camera != cam:
            continue
        for f in np.unique(blk.frame)[:200]:
            T = np.eye(4)
            for link in blk.chain:
                Ti = problem.sequences[link.index].T[f] if link.kind == "seq" else problem.poses[link.index].T
                T = T @ (Ti if link.direct else geometry.invert(Ti))
            zs.append(T[2, 3])
    return float(np.median(zs)) if zs else 1.0
