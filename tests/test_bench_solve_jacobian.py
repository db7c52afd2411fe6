"""The analytic Jacobian the solve benchmark hands to scipy.optimize.least_squares
(bench.bench_solve.AnalyticResiduals: our sparse Jacobian, rotation columns times the SO(3) left
Jacobian of the step) against central differences of the same residual function, away from the
start (a random step, so the left-Jacobian correction matters)."""

from __future__ import annotations

import numpy as np

from bench.bench_solve import AnalyticResiduals
from pixart_cli.testing.synthetic import lab_problem


def test_analytic_jacobian_matches_central_differences() -> None:
    prob, _ = lab_problem(12, seed=4)
    ar = AnalyticResiduals(prob)
    rng = np.random.default_rng(0)
    x = rng.normal(0, 2e-2, ar.n)            # rotations of ~1 deg: J_l differs from I by ~1e-2
    J = ar.jac(x).toarray()
    assert J.shape == (len(ar.fun(x)), ar.n)
    eps = 1e-6
    for i in rng.choice(ar.n, 40, replace=False):
        e = np.zeros(ar.n)
        e[i] = eps
        fd = (ar.fun(x + e) - ar.fun(x - e)) / (2 * eps)
        # central differences: error ~eps^2 times the third derivative; columns are O(1e3)
        assert np.abs(fd - J[:, i]).max() <= 1e-5 * max(1.0, np.abs(fd).max()), i
