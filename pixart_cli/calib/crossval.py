"""``--cross-validate``: solve two disjoint halves of the presses (even / odd frame indices) and
report how far the two calibrations disagree: camera positions (mm) and the projection difference
over a grid on each image (px), mrcal's check of whether the reported uncertainty is real.

The projection difference at a pixel: unproject with half A's intrinsics, place the point at the
camera's median board distance, carry it through half A's pose into the reference frame and half
B's pose into the camera, project with half B's intrinsics.
"""

from __future__ import annotations

import copy
import logging
from typing import Any

import numpy as np

from pixart_cli import cameras, geometry
from pixart_cli.calib.build import Mapping
from pixart_cli.calib.jobio import ParsedJob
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
    """Per camera: position difference (mm) and RMS / max projection difference (px)."""
    from pixart_cli.stages.solve import camera_poses, default_options

    halves = []
    for parity in (0, 1):
        p, m = _half(sol.problem, mp, parity)
        s = solve(p, options or default_options())
        halves.append((s, m))
    (sa, ma), (sb, mb) = halves
    pa, pb = camera_poses(pj, sa.problem, ma), camera_poses(pj, sb.problem, mb)
    common = sorted(pa.keys() & pb.keys())
    G = np.eye(4)
    if len(common) >= 2:   # the two halves' reference frames differ by their gauge: align B to A
        from pixart_cli.calib.init import mean_transform
        G = mean_transform([pa[k][0] @ geometry.invert(pb[k][0]) for k in common])
        pb = {k: (G @ v[0], v[1]) for k, v in pb.items()}
    out: dict[str, Any] = {"split": "even / odd press index", "cameras": [],
                           "converged": [bool(sa.success), bool(sb.success)],
                           "alignment": "half B's camera poses rigidly aligned to half A's (mean offset)",
                           "alignment_T": G.tolist()}
    for k, pk in sorted(mp.cam.items()):
        if k not in pa or k not in pb:
            continue
        name = pj.cams[k].name
        TA, TB = pa[k][0], pb[k][0]
        dpos = float(np.linalg.norm(TA[:3, 3] - TB[:3, 3]) * 1000.0)
        ca, cb = sa.problem.cameras[pk], sb.problem.cameras[pk]
        model = cameras.get(ca.model)
        w = pj.cams[k].width or int(round(2 * model.pinhole(ca.values)[2] + 1))
        h = pj.cams[k].height or int(round(2 * model.pinhole(ca.values)[3] + 1))
        gu, gv = np.meshgrid(np.linspace(0, w - 1, GRID[0]), np.linspace(0, h - 1, GRID[1]))
        uv = np.stack([gu.ravel(), gv.ravel()], axis=1)
        rays, ok = model.unproject(ca.values, uv)
        depth = _median_depth(sol.problem, pk)
        X = rays * (depth / np.maximum(rays[:, 2:3], 1e-9))
        Xb = geometry.transform(geometry.invert(TB) @ TA, X)
        uvb, okb = model.project(cb.values, Xb)
        good = ok & okb & (rays[:, 2] > 1e-6)
        d = np.linalg.norm(uvb - uv, axis=1)[good]
        out["cameras"].append({
            "camera": name, "position_difference_mm": round(dpos, 3),
            "projection_rms_px": float(np.sqrt(np.mean(d ** 2))) if len(d) else None,
            "projection_max_px": float(d.max()) if len(d) else None,
            "depth_m": round(depth, 4), "values_a": [float(v) for v in ca.values],
            "values_b": [float(v) for v in cb.values]})
    return out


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
