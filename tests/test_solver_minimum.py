"""The batched solver core reaches the same minimum as the per-block core it replaced.

The golden file holds, for each synthetic problem below, the final cost, the free global
parameters and their sigmas found before the batching (tests/data/solver_minimum_golden.json
says by which commit). Same data, same start, same stopping rule: the cost must agree to 1e-7
relative (LM stops on a relative decrease of 1e-10, so the minimum's cost is defined to ~1e-10;
1e-7 is the suite's tolerance for costs compared across machines, tests/tolerance.py)
and every parameter to 1e-3 of its own sigma (weakly determined ones move by ~1e-8 relative
between builds, far inside that)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pixart_cli.geometry import matrix_to_rotvec
from pixart_cli.solver import SolveOptions, solve
from pixart_cli.testing.synthetic import lab_problem
from tests.tolerance import confirm_equal

GOLDEN = json.loads((Path(__file__).parent / "data" / "solver_minimum_golden.json").read_text())
CASES = {
    "lab_eucm": (dict(n_presses=60, seed=1, n_side=2, spacing=1.0, model="eucm"), None),
    "lab_pinhole": (dict(n_presses=120, seed=2, n_side=2, spacing=1.0, model="pinhole"), None),
    "lab_radtan": (dict(n_presses=120, seed=3, n_side=2, spacing=1.0, model="radtan"), None),
    "lab_planar": (dict(n_presses=80, seed=4, n_side=2, spacing=1.0, model="eucm", planar=True),
                   None),
    "grid16": (dict(n_presses=300, seed=5, n_side=4, spacing=0.8, model="pinhole"), None),
    "lab_huber": (dict(n_presses=60, seed=6, n_side=2, spacing=1.0, model="eucm"), "huber"),
}


def _params(prob) -> np.ndarray:
    out: list[float] = []
    for c in prob.cameras:
        out += list(np.asarray(c.values)[~np.asarray(c.fixed)])
    for p in prob.poses:
        if not p.constant:
            out += list(p.T[:3, 3]) + list(matrix_to_rotvec(p.T[:3, :3]))
    return np.array(out)


@pytest.mark.parametrize("name", sorted(CASES))
def test_same_minimum_as_before_batching(name: str) -> None:
    kw, loss = CASES[name]
    want = GOLDEN["cases"][name]
    prob, _ = lab_problem(**kw)
    if loss:
        prob.loss = loss
    sol = solve(prob, SolveOptions(outlier_rejection=False))
    assert sol.success
    # the tolerances of every cross-machine comparison (tests/tolerance.py, issue 11)
    confirm_equal(sol.final_cost, want["cost"], eps=1e-7, relative=True, what=f"{name} cost")
    sd = np.array(want["sd"])
    assert np.all(np.isfinite(sd)) and np.all(sd > 0)
    confirm_equal(_params(prob), want["x"], eps=1e-3, sigma=sd, what=f"{name} parameters")
    # the sigmas themselves (covariance from the batched Schur step) agree closely
    confirm_equal(np.sqrt(np.diag(sol.covariance)), sd, eps=1e-6, relative=True, what=f"{name} sigmas")


@pytest.mark.parametrize("name,status", [("lab_eucm", "converged_global"), ("grid16", "converged_ftol")])
def test_global_step_stop_is_within_its_tolerance_of_the_minimum(name: str, status: str) -> None:
    """``global_step_sigma`` (the solve stage's 1e-3) stops once three steps in a row move the global
    parameters by less than that many of their joint sigma: the solution it stops at is the full
    minimum's to a small fraction of every sigma (asserted: 0.02; the 16-camera night measures 0.006,
    docs/solver.md), its cost within a hundredth of a noise unit (chi-square 0.01, i.e. 0.005 of the
    cost of whitened residuals times the variance factor), and it never takes more iterations. The
    EUCM lab stops by it (11 iterations against 12); the grid converges by ftol first (8 and 8)."""
    kw, _ = CASES[name]
    full_p, _ = lab_problem(**kw)
    full = solve(full_p, SolveOptions(outlier_rejection=False))
    stop_p, _ = lab_problem(**kw)
    stop = solve(stop_p, SolveOptions(outlier_rejection=False, global_step_sigma=1e-3))
    assert stop.success and stop.status == status
    assert stop.iterations <= full.iterations and full.status == "converged_ftol"
    sd = np.sqrt(np.diag(full.covariance))
    confirm_equal(_params(stop_p), _params(full_p), eps=0.02, sigma=sd, what=f"{name} parameters")
    assert 0.0 <= stop.final_cost - full.final_cost < 0.005 * full.sigma2
