"""Outlier rejection by studentized residuals (pixart_cli.solver.outliers).

The hat blocks are checked against a dense ``J_i H^-1 J_i^T``; on pure Gaussian noise the
studentized norms must be 2-D standard normal norms (mean square 2) and nothing is flagged at
5 sigma; outliers injected with an expected studentized size of 5.5-8 sigma are flagged at the
rate the threshold implies, and a threshold moved off 5 fails."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from pixart_cli.solver import SolveOptions, solve
from pixart_cli.solver.evaluation import evaluate, point_weights
from pixart_cli.solver.layout import Layout
from pixart_cli.solver.normal import assemble
from pixart_cli.solver.outliers import hat_blocks, studentized_norms
from pixart_cli.testing.synthetic import lab_problem

NO_REJECTION = SolveOptions(outlier_rejection=False, compute_covariance=False)


def _fit(prob):
    """Solve ``prob`` in place without rejection; the layout and evaluation at the solution."""
    solve(prob, NO_REJECTION)
    lay = Layout(prob)
    st = lay.initial_state()
    act = [b.used for b in lay.blocks]
    return lay, evaluate(lay, st, act), act


@pytest.mark.parametrize("kw", [dict(n_presses=15, seed=3),
                                dict(n_presses=20, seed=4, planar=True),
                                dict(n_presses=30, seed=5, n_side=3, spacing=0.9, model="pinhole")])
def test_hat_blocks_equal_dense(kw: dict) -> None:
    """The Schur-form hat blocks equal J_i H^-1 J_i^T of the dense normal matrix, and their
    traces sum to the number of free parameters (the hat matrix is a projection)."""
    prob, _ = lab_problem(**kw)
    lay, ev, act = _fit(prob)
    ne = assemble(lay, ev.blocks, point_weights(prob, ev, act), ev.prior)
    H, _ = ne.to_dense()
    D = np.sqrt(np.diag(H))
    Hi = np.linalg.inv(H / np.outer(D, D)) / np.outer(D, D)      # equilibrated: H has cond ~1e12
    F, d = lay.n_global, lay.seq_dof[0]
    hb = hat_blocks(lay, ev, act)
    worst = 0.0
    trace = 0.0
    for b, (e, bi) in enumerate(zip(ev.blocks, lay.blocks, strict=True)):
        for i in np.flatnonzero(e.valid):
            J = np.zeros((2, len(H)))
            J[:, bi.gcols] = e.Jg[i]
            k = bi.bidx[i]
            J[:, F + k * d:F + (k + 1) * d] = e.Js[i]
            worst = max(worst, float(np.abs(J @ Hi @ J.T - hb[b][i]).max()))
            trace += float(np.trace(hb[b][i]))
    assert worst < 1e-6
    assert trace == pytest.approx(F + lay.n_board, rel=1e-6)


def test_pure_noise_studentized_norms_are_standard() -> None:
    """Pure Gaussian noise at the stated sigma: the studentized norms pooled over seeds have mean
    square 2 (chi-square, 2 dof; ~5k points, correlated within a view, spread ~2-3 %), while the raw fitted
    norms are visibly shrunk by the board poses (mean square 2 (1 - mean leverage) ~1.4). A
    leverage correction 20 % off moves the mean square by > 5 %."""
    t2, r2 = [], []
    for seed in range(6):
        prob, _ = lab_problem(150, seed=300 + seed, n_side=2, spacing=1.5)
        lay, ev, act = _fit(prob)
        for t, e in zip(studentized_norms(lay, ev, act), ev.blocks, strict=True):
            m = e.valid & np.isfinite(t)
            t2.append(t[m] ** 2)
            r2.append(np.einsum("mi,mi->m", e.r, e.r)[m])
    t2c, r2c = np.concatenate(t2), np.concatenate(r2)
    assert len(t2c) > 2000
    assert 0.95 < np.mean(t2c) / 2.0 < 1.05, np.mean(t2c) / 2.0
    assert np.mean(r2c) / 2.0 < 0.85


@pytest.mark.parametrize("n_seeds", [pytest.param(4, id="4seeds"),
                                     pytest.param(24, id="24seeds", marks=pytest.mark.slow)])
def test_pure_noise_flags_nothing_at_five_sigma(n_seeds: int) -> None:
    """Many seeds of pure Gaussian noise (mixed geometry: presses seen by one to four cameras):
    no point is rejected at the default 5 sigma (2-D tail exp(-12.5) ~ 4e-6 per point, ~0.01
    expected over ~3k points, ~0.1 over the slow ensemble's ~20k)."""
    n_points = 0
    flagged = 0
    for seed in range(n_seeds):
        prob, _ = lab_problem(100, seed=400 + seed, n_side=2, spacing=1.0 + 0.2 * (seed % 5))
        sol = solve(prob, SolveOptions(compute_covariance=False))
        n_points += sum(int(v.sum()) for v in sol.valid)
        flagged += sol.n_outliers
        assert sol.n_outliers == sum(sol.outliers_per_camera.values())
        assert set(sol.outliers_per_camera) == {c.name for c in prob.cameras}
    assert n_points > 600 * n_seeds
    assert flagged == 0


def _inject(prob, rng: np.random.Generator, fraction: float = 0.12):
    """Displace one point in ``fraction`` of the views so that its expected studentized norm at
    the clean fit is k ~ U(5.5, 8): whitened offset ``k e / sqrt(e^T (I - h) e)`` along a random
    unit e, h the point's hat block. Returns per block the (M,) injected k (0 = clean)."""
    clean = copy.deepcopy(prob)
    lay, ev, act = _fit(clean)
    hb = hat_blocks(lay, ev, act)
    ks = []
    for b, blk in enumerate(prob.blocks):
        k_b = np.zeros(len(blk.frame))
        for f in np.unique(blk.frame):
            idx = np.flatnonzero((blk.frame == f) & ev.blocks[b].valid)
            if len(idx) < 4 or rng.random() > fraction:
                continue
            i = int(rng.choice(idx))
            h = hb[b][i]
            a = rng.uniform(0, 2 * np.pi)
            e = np.array([np.cos(a), np.sin(a)])
            k = rng.uniform(5.5, 8.0)
            d = k * e / np.sqrt(e @ (np.eye(2) - h) @ e)
            blk.uv[i] = blk.uv[i] + d * blk.sigma[i]
            k_b[i] = k
        ks.append(k_b)
    return ks


@pytest.mark.parametrize("threshold, expect_pass", [
    pytest.param(5.0, True, id="threshold5"),
    pytest.param(7.1, False, id="threshold7.1-fails", marks=pytest.mark.slow)])
def test_injected_outliers_are_flagged(threshold: float, expect_pass: bool) -> None:
    """Outliers of 5.5-8 studentized sigmas among Gaussian noise: with noise of 1 sigma on top,
    P(flagged) at threshold 5 is P(|k + z| > 5), 0.69 at 5.5, 0.98 at 7, 0.999 at 8, ~0.91 over
    the band; points of frames without an injected outlier are not flagged. The same data with the threshold at 7.1 misses most of
    5.5-7 (the mutation the issue names), so the recall checks fail."""
    rng = np.random.default_rng(11)
    ks, flags, clean_flags, n_clean = [], [], 0, 0
    for seed in range(4):
        prob, _ = lab_problem(70, seed=500 + seed, n_side=2, spacing=1.2)
        kb = _inject(prob, rng, fraction=0.15)
        sol = solve(prob, SolveOptions(outlier_sigma=threshold, compute_covariance=False))
        # a board frame left without redundancy by a rejection is dropped whole (lm.
        # _drop_bare_frames): the clean points counted are those of frames without an injection
        hit = set()
        for blk, k in zip(prob.blocks, kb, strict=True):
            hit |= set(blk.frame[k > 0].tolist())
        for blk, k, o, v in zip(prob.blocks, kb, sol.outlier, sol.valid, strict=True):
            ks.append(k[k > 0])
            flags.append(o[k > 0])
            clean = v & ~np.isin(blk.frame, list(hit))
            clean_flags += int((o & clean).sum())
            n_clean += int(clean.sum())
    k, f = np.concatenate(ks), np.concatenate(flags)
    assert len(k) > 40
    ok = (np.mean(f) >= 0.8 and np.mean(f[k >= 7.0]) >= 0.95 and np.mean(f[k < 6.5]) >= 0.6
          and clean_flags <= 2)
    print(f"threshold {threshold}: {len(k)} injected, recall {np.mean(f):.3f} (k >= 7: "
          f"{np.mean(f[k >= 7.0]):.3f}, k < 6.5: {np.mean(f[k < 6.5]):.3f}), clean flagged "
          f"{clean_flags} of {n_clean}")
    assert ok == expect_pass, (np.mean(f), np.mean(f[k >= 7.0]), np.mean(f[k < 6.5]), clean_flags,
                               n_clean)


def test_outlier_sigma_zero_is_off() -> None:
    prob, _ = lab_problem(40, seed=7, outlier_fraction=0.05)
    sol = solve(prob, SolveOptions(outlier_sigma=0.0, compute_covariance=False))
    assert sol.n_outliers == 0 and sol.outlier_rounds == 0
    assert not any(o.any() for o in sol.outlier)
