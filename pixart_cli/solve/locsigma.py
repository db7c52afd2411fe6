"""The localisation uncertainty table of result.json (``extra.localisation``; solver/locsigma.py
does the geometry, docs/plan.md defines the figures).

From the solution covariance of every camera's intrinsics and pose (board poses marginalised), the
1-sigma horizontal error of an LED at height h localised by each camera (plane hit) and by the best
camera pair (triangulated), over a grid of the floor: n, p50, p95, max over the seen floor, per camera
and pooled. ``calib_*`` is the calibration's part alone; ``total_*`` adds the pixel noise of one
averaged blink (``noise_px``, the median point standard error of the solve). The covariance is made
gauge-free for the rigid motions the frame does not fix (x, y and yaw in a floor frame, all six
otherwise). The joint absolute covariance is stored too (``cameras`` layout, ``covariance``) so
``pixart localize`` and ``pixart plan`` can use it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pixart_cli.solve.jobio import ParsedJob
from pixart_cli.solver import Solution
from pixart_cli.solver import locsigma as ls

FLOOR3 = ("tx", "ty", "rz")
RIGID6 = ("tx", "ty", "tz", "rx", "ry", "rz")
COMPONENTS = ("tx", "ty", "tz", "rx", "ry", "rz")
DEFINITION = ("sigma_mm = sqrt(trace Sigma_xy): RMS horizontal error of an LED at height_m localised "
              "by one camera (where its ray meets z = height_m) or by the best camera pair (closest "
              "point of the two rays), from the solution covariance of the intrinsics and camera poses "
              "after removing the rigid motions in 'removed' (docs/plan.md)")


def joint(pj: ParsedJob, sol: Solution, poses: dict[int, tuple[np.ndarray, str | None]],
          values: dict[int, np.ndarray]) -> tuple[list[ls.LocCamera], list[int], np.ndarray]:
    """(cameras, their job indices, joint absolute covariance (n, n)) in the layout of
    ``ls.offsets``; rows of fixed or undetermined parameters are zero."""
    from pixart_cli import cameras as registry

    idx = {n: i for i, n in enumerate(sol.param_names)}
    C = np.asarray(sol.covariance, dtype=float)
    cams: list[ls.LocCamera] = []
    jobi: list[int] = []
    rows: list[int] = []
    for k, spec in enumerate(pj.cams):
        if k not in poses or k not in values or spec.width is None or spec.height is None:
            continue
        T, pname = poses[k]
        params = registry.info(spec.model).params
        r = [idx.get(f"{spec.name}.{p}", -1) for p in params]
        r += [idx.get(f"pose:{pname}.{c}", -1) if pname else -1 for c in COMPONENTS]
        cams.append(ls.LocCamera(spec.name, spec.model, np.asarray(values[k], dtype=float),
                                 np.asarray(T, dtype=float), int(spec.width), int(spec.height)))
        jobi.append(k)
        rows += r
    n = len(rows)
    out = np.zeros((n, n))
    ra = np.asarray(rows)
    ok = ra >= 0
    if ok.any() and C.size:
        sub = C[np.ix_(ra[ok], ra[ok])]
        sub = np.where(np.isfinite(sub), sub, 0.0)
        out[np.ix_(np.flatnonzero(ok), np.flatnonzero(ok))] = sub
    return cams, jobi, 0.5 * (out + out.T)


def noise_px(pj: ParsedJob, sol: Solution) -> float:
    """Pixel noise of one averaged blink: the median stated point error, scaled by the residual
    variance factor when above 1."""
    s = np.concatenate([b.sigma for b in pj.blocks if len(b.sigma)]) if pj.blocks else np.zeros(0)
    base = float(np.median(s)) if len(s) else 0.1
    f = float(sol.sigma2) if np.isfinite(sol.sigma2) else 1.0
    return base * np.sqrt(max(f, 1.0))


def table(pj: ParsedJob, sol: Solution, poses: dict[int, tuple[np.ndarray, str | None]],
          values: dict[int, np.ndarray], floor: bool, heights: list[float] | None = None,
          step_m: float = 0.05) -> dict[str, Any] | None:
    """``extra.localisation`` of result.json (None without cameras)."""
    cams, _, C = joint(pj, sol, poses, values)
    if not cams:
        return None
    removed = FLOOR3 if floor else RIGID6
    marks = (sol.extra or {}).get("floor_marks") or {}
    marked = bool(marks.get("used"))   # solve/marks.py: x, y, yaw fixed by marked floor points
    Cr = C
    s = noise_px(pj, sol)
    if heights is None:
        hs = sorted({float(v.height_m) for v in pj.seqs.values() if v.height_m is not None}) or [0.45]
    else:
        hs = heights
    rows = []
    for h in hs:
        cal, tot = ls.height_map_pair(cams, Cr, h, step_m, s, align=not marked)   # one set of rays
        rows.append({
            "height_m": h,
            "calib_single": ls.stats(cal.single.ravel()), "calib_pair": ls.stats(cal.pair),
            "total_single": ls.stats(tot.single.ravel()),
            "cameras": {c.name: {"calib": ls.stats(cal.single[i]), "total": ls.stats(tot.single[i])}
                        for i, c in enumerate(cams)}})
    F = ls.frame_covariance(cams, C, removed)
    fs = np.sqrt(np.clip(np.diag(F), 0, None))
    frame = {"kind": "floor" if floor else "pose_priors", "fixed_by_data": (
                 ["z", "roll", "pitch"] if floor else []),
             "anchored_by": "camera pose priors" if np.any(fs > 0) else "a constant transform",
             "sigma": {k: round(float(v) * (1000.0 if k.startswith("t") else 1000.0), 4)
                       for k, v in zip(removed, fs, strict=True)},
             "sigma_units": "mm for tx ty tz, mrad for rx ry rz"}
    if marked:
        frame.update(kind=("floor_marked" if floor else "marked"), fixed_by_marks=["x", "y", "yaw"],
                     anchored_by=f"{marks['used']} presses on marked floor points", marks=marks["marks"],
                     moved=marks["moved"])
    return {"definition": DEFINITION, "removed": [] if marked else list(removed), "noise_px": round(s, 4),
            "frame": frame,
            "grid_step_m": step_m, "heights": rows,
            "cameras": [{"name": c.name, "model": c.model, "n_params": c.n} for c in cams],
            "covariance": C.tolist()}
