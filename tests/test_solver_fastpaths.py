"""The solver core's fast paths equal its general ones (issue 13): the normal equations formed from
a group's one [Js | Jg | r] array (unit weights skipped, Hgg with gg and Hbb with gb in one product)
equal those stacked block by block and those summed per observation, under weights that are not
all 1 too; the Gauss-Jordan inverse of the board blocks equals LAPACK's and hands singular or
indefinite stacks back; the Schur step with the run-pair sums still equals the dense solve."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from bench.bench_mrcal import chessboard_problem, lab_square_problem
from pixart_cli.solver import SolveOptions, solve
from pixart_cli.solver.layout import Layout
from pixart_cli.solver.lm import _evaluate, point_weights
from pixart_cli.solver.normal import _block_inv, _spd_inv, assemble
from pixart_cli.testing.synthetic import lab_problem


def _three_ways(prob, active_frac: float, rng: np.random.Generator):
    lay = Layout(prob)
    st = lay.initial_state()
    used = [b.used.copy() for b in lay.blocks]
    active = [u & (rng.random(len(u)) < active_frac) for u in used]
    ev = _evaluate(lay, st, active)
    w = point_weights(prob, ev, active)
    fused = assemble(lay, ev.blocks, w, ev.prior, ev.groups)      # the group arrays as evaluated
    stacked = assemble(lay, ev.blocks, w, ev.prior)               # stacked from the blocks
    for g in lay.groups:
        g.view_rows = None                                       # per observation
    per_obs = assemble(lay, ev.blocks, w, ev.prior, ev.groups)
    return fused, stacked, per_obs


@pytest.mark.parametrize("loss,frac", [("linear", 1.0), ("linear", 0.9), ("cauchy", 1.0)])
@pytest.mark.parametrize("which", ["lab", "chessboard", "square"])
def test_fused_assembly_equals_general_paths(which: str, loss: str, frac: float) -> None:
    """All weights 1 (least squares, every point in), some 0 (points out), IRLS weights (Cauchy);
    the lab's 3- and 4-point views, 70-point chessboard views and complete 4-point square boards:
    the same dense matrix and gradient to rounding (1e-12 of the largest entry)."""
    rng = np.random.default_rng(4)
    if which == "lab":
        prob, _ = lab_problem(40, seed=5)
    elif which == "chessboard":
        prob = chessboard_problem(3, 12, seed=2, model="radtan").problem
    else:
        prob = lab_square_problem(2, 60, seed=1, model="pinhole").problem
    prob.loss = loss
    prob.loss_scale = 1.0
    fused, stacked, per_obs = _three_ways(prob, frac, rng)
    Hf, gf = fused.to_dense()
    for other in (stacked, per_obs):
        Ho, go = other.to_dense()
        assert np.abs(Hf - Ho).max() <= 1e-12 * np.abs(Hf).max()
        assert np.abs(gf - go).max() <= 1e-12 * np.abs(gf).max()
    # and the Schur step of the fused equations is the dense damped solve
    lam = 1e-3
    hg, hbs, _ = fused.solve(lam)
    h = np.concatenate([hg] + [hb.ravel() for hb in hbs if hb is not None])
    dense = np.linalg.solve(Hf + lam * np.diag(fused.dense_damping()), -gf)
    assert np.allclose(h, dense, atol=1e-6 * np.abs(dense).max())


def test_spd_inverse_equals_lapack_and_hands_back_bad_stacks() -> None:
    rng = np.random.default_rng(0)
    A = rng.normal(size=(150, 6, 9))
    D = np.exp(rng.uniform(-4, 4, (150, 6)))          # unequal units, as translations and angles
    B = D[:, :, None] * (A @ A.transpose(0, 2, 1) + 1e-3 * np.eye(6)) * D[:, None, :]
    X = _spd_inv(B)
    assert X is not None
    ref = np.linalg.inv(B)
    assert np.all(np.abs(X - ref) <= 1e-9 * np.abs(ref).max(axis=(1, 2))[:, None, None])
    bad = B.copy()
    bad[7] = -bad[7]                                  # indefinite: a pivot is negative
    assert _spd_inv(bad) is None
    np.testing.assert_allclose(_block_inv(bad), np.linalg.inv(bad), rtol=1e-9, atol=1e-12)
    sing = B.copy()
    sing[3] = 0.0                                     # no information: pseudo-inverse (zero)
    assert _spd_inv(sing) is None
    out = _block_inv(sing)
    assert np.all(np.isfinite(out)) and np.abs(out[3]).max() == 0.0


def test_allocator_tuning_keeps_the_minimum() -> None:
    """The solve (which tunes malloc once per process) reaches the same minimum twice in a row
    and as a fresh copy: the tuning changes where arrays live, not what is computed."""
    cb = lab_square_problem(2, 80, seed=2, model="radtan")
    opts = SolveOptions(outlier_rejection=False, compute_covariance=False)
    a = solve(copy.deepcopy(cb.problem), opts)
    b = solve(copy.deepcopy(cb.problem), opts)
    assert a.final_cost == b.final_cost and a.iterations == b.iterations
