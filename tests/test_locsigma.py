"""Predicted localisation sigma (solver/locsigma.py) against Monte Carlo: calibrations drawn from
the covariance, LEDs localised exactly (unprojection, plane hit), aligned in x, y, yaw over the seen
floor as the prediction assumes; the spread must match the linear prediction."""

from __future__ import annotations

import numpy as np
import pytest

from pixart_cli import geometry, io
from pixart_cli.models.result import Result
from pixart_cli.solver import locsigma as ls
from tests.conftest import SAMPLES


def _cams() -> list[ls.LocCamera]:
    r = io.read_model(SAMPLES / "out" / "result.json", Result)
    return [ls.LocCamera(c.name, c.model, np.asarray(c.values), np.asarray(c.T_ref_cam),
                         c.image_width or 1024, c.image_height or 768) for c in r.cameras]


def _perturb(c: ls.LocCamera, d: np.ndarray) -> ls.LocCamera:
    P = len(c.values)
    T = c.T.copy()
    T[:3, 3] += d[P:P + 3]
    T[:3, :3] = geometry.rotvec_to_matrix(d[P + 3:]) @ T[:3, :3]
    return ls.LocCamera(c.name, c.model, c.values + d[:P], T, c.width, c.height)


def _fit2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ca, cb = a.mean(0), b.mean(0)
    A, B = a - ca, b - cb
    th = np.arctan2(np.sum(A[:, 0] * B[:, 1] - A[:, 1] * B[:, 0]), np.sum(A * B))
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    return A @ R.T + cb


@pytest.mark.parametrize("h", [0.15, 0.9])
def test_sigma_matches_monte_carlo(h: float) -> None:
    cams = _cams()
    rng = np.random.default_rng(1)
    n = ls.offsets(cams)[-1] + cams[-1].n
    scale = np.concatenate([np.r_[np.zeros(2), 3.0, 3.0, 2.0, 2.0, np.full(3, 0.004), np.full(3, 0.002)]
                            for _ in cams])   # alpha, beta fixed; px; m; rad
    A = rng.normal(size=(n, n)) * 0.3 + np.eye(n)
    C = (scale[:, None] * (A @ A.T) * scale[None, :]) / n
    hm = ls.height_map(cams, C, h, step_m=0.1, pairs=False)
    grid = hm.grid
    uvs = [ls.project(c, grid) for c in cams]
    L = np.linalg.cholesky(C + 1e-18 * np.eye(n))
    off = ls.offsets(cams)
    err2 = []
    for _ in range(200):
        d = L @ rng.normal(size=n)
        hits, truth = [], []
        for i, c in enumerate(cams):
            uv, ok = uvs[i]
            ok = ok & np.isfinite(hm.single[i])
            pc = _perturb(c, d[off[i]:off[i] + c.n])
            hits.append(ls._plane(*ls.rays(pc.model, pc.values, pc.T, uv[ok]), h))
            truth.append(grid[ok, :2])
        H, T = np.concatenate(hits), np.concatenate(truth)
        err2.append(np.sum((_fit2(H, T) - T) ** 2, axis=1))
    mc = 1000 * np.sqrt(np.mean(err2, axis=0))
    pred = np.concatenate([hm.single[i][np.isfinite(hm.single[i])] for i in range(len(cams))])
    ratio = mc / pred
    # 200 draws: the RMS of each point is within ~10 % (chi2 with 400 dof); linearisation adds little
    assert 0.85 < np.median(ratio) < 1.15
    assert np.percentile(np.abs(ratio - 1), 90) < 0.2


def test_pixel_noise_adds_in_quadrature() -> None:
    cams = _cams()[:1]
    c = cams[0]
    uv = np.array([[512.0, 384.0], [100.0, 600.0]])
    J, Ju = ls.plane_jacobians(c, uv, 0.45)
    C = np.zeros((c.n, c.n))
    s = ls.sigma_mm(J, C, Ju, 0.2)
    # at the image centre a pixel covers (Z - h) / f metres
    Z = c.T[2, 3]
    f = float(c.values[2])
    assert s[0] == pytest.approx(1000 * 0.2 * np.sqrt(2) * (Z - 0.45) / f, rel=0.05)
