"""Is the predicted localisation sigma honest? Several simulated labs (the simulator's truth
cameras and LED visibility, 0.1 px point noise): a robot session of flat presses at 0.45 m and a
hand session of tilted presses, solved by the default pipeline; true LED projections over the floor
localised per camera, aligned to the truth in x, y and yaw only (pooled over the floor, as the
prediction assumes), against result.json's predicted sigma (issue 14: pooled RMS of error/sigma
within 0.7-1.4)."""

from __future__ import annotations

import numpy as np
import pytest

from bench import bench_plan as bp
from pixart_cli.solver import locsigma as ls

SEEDS = (1, 2, 3, 4)
HEIGHTS = (0.15, 0.45, 0.9)


def _ratios(seed: int) -> dict[float, np.ndarray]:
    rig, truth = bp.lab(seed)
    rng = np.random.default_rng(seed + 300)
    poses = bp.random_floor(rig, truth, 60, rng) + bp.mixed(rig, truth, 30, 1.0, [0.45, 0.9], rng,
                                                           grid=False, floor_heights=[0.45])
    res = bp.solve_sets(rig, bp.observe(rig, truth, poses, np.random.default_rng(seed + 400)), poses)
    loc = res.extra["localisation"]
    C = np.asarray(loc["covariance"])
    est = [ls.LocCamera(c.name, c.model, np.asarray(c.values), np.asarray(c.T_ref_cam), c.image_width or 1024,
                        c.image_height or 768) for c in res.cameras]
    tru = {t.name: t for t in truth}
    out = {}
    for h in HEIGHTS:
        hm = ls.height_map(est, C, h, 0.05, 0.0, pairs=False)
        hits, ref, sig = [], [], []
        for i, e in enumerate(est):
            t = tru[e.name]
            uv, ok = ls.project(ls.LocCamera(t.name, t.model, t.values, t.T_ref_cam, e.width, e.height), hm.grid)
            ok &= np.isfinite(hm.single[i])
            hits.append(ls._plane(*ls.rays(e.model, e.values, e.T, uv[ok]), h))
            ref.append(hm.grid[ok, :2])
            sig.append(hm.single[i, ok])
        H, R, S = np.concatenate(hits), np.concatenate(ref), np.concatenate(sig)
        ca, cb = H.mean(0), R.mean(0)
        A, B = H - ca, R - cb
        th = np.arctan2(np.sum(A[:, 0] * B[:, 1] - A[:, 1] * B[:, 0]), np.sum(A * B))
        Rm = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        err = 1000 * np.linalg.norm(A @ Rm.T + cb - R, axis=1)
        out[h] = err / S
    return out


@pytest.mark.slow
def test_predicted_sigma_is_honest_over_seeds() -> None:
    per = [_ratios(s) for s in SEEDS]
    pooled = np.sqrt(np.mean(np.concatenate([r[h] ** 2 for r in per for h in HEIGHTS])))
    print("pooled RMS error/sigma", pooled, {h: float(np.sqrt(np.mean(np.concatenate([r[h] ** 2 for r in per]))))
                                             for h in HEIGHTS})
    assert 0.7 <= pooled <= 1.4
