"""The EUCM beta check of the solve (solve/handle.py): 2 LM iterations from the held minimum when
they decide clearly, going on to 5 otherwise, with the same decisions."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from pixart_cli.solve import handle
from pixart_cli.solve.build import build_problem
from pixart_cli.solve.init import starts
from pixart_cli.solve.jobio import parse
from tests.conftest import SAMPLES

FISHEYE = Path(__file__).parent / "data" / "visgeom" / "eucm_7poses" / "job.json"


def _problem(path: Path):
    pj = parse(json.loads(path.read_text()), path.parent, "job")
    values = [c.values.copy() for c in pj.cams]
    fixed = [c.fixed.copy() for c in pj.cams]
    _, poses, seq_T = starts(pj, values)[0]
    return build_problem(pj, values, fixed, poses, seq_T)[0]


def _solve_counted(problem, monkeypatch, opts=None):
    """_solve_handled (default options unless ``opts``) with the max_iterations of every LM solve
    it made; the iterations it counted are those of its solves."""
    calls: list[int] = []
    taken: list[int] = []
    inner = handle.solve

    def counted(p, o):
        calls.append(o.max_iterations)
        sol = inner(p, o)
        taken.append(sol.iterations)
        return sol

    monkeypatch.setattr(handle, "solve", counted)
    tally = [0]
    sol, refix, holds = handle._solve_handled(problem, opts or handle.default_options(), tally)
    assert tally[0] == sum(taken) and tally[0] > sol.iterations > 0
    return sol, refix, holds, calls


def test_lab_check_stops_after_two_iterations(monkeypatch) -> None:
    """The sample's 4 lab cameras: the held solve, then a 2-iteration check whose rises (< 0.05)
    are far below the limit of 9 (beta undetermined): every beta held, the held solve is the answer."""
    sol, refix, holds, calls = _solve_counted(_problem(SAMPLES / "out" / "job.json"), monkeypatch)
    assert calls == [400, handle.CHECK_FIRST]
    assert len(holds) == 4 and all(h.kept for h in holds)
    assert all(h.chi2_rise is not None and h.chi2_limit == 9.0 and h.chi2_rise * 10 < 9 for h in holds)
    assert sorted(k for k, why in refix if why == "alpha_beta") == [0, 1, 2, 3]


def test_unclear_check_runs_its_five_iterations(monkeypatch) -> None:
    """Without the margin (no check counts as clear) the check goes on from its CHECK_FIRST
    iterations to CHECK_ITERATIONS (LM's damping state carried over): its end is, to the bit,
    that of a check of CHECK_ITERATIONS run from the held minimum; the same decisions, rises that
    grew, the same final cost to 1e-9 (the held solve in both)."""
    sol, _, holds, _ = _solve_counted(_problem(SAMPLES / "out" / "job.json"), monkeypatch)
    monkeypatch.setattr(handle, "CHECK_MARGIN", float("inf"))
    checks: list = []
    inner = handle._check

    def kept(problem, held, opts, iterations, tally):
        checks.append((copy.deepcopy(held), inner(problem, held, opts, iterations, tally)))
        return checks[-1][1]

    monkeypatch.setattr(handle, "_check", kept)
    sol5, _, holds5, calls = _solve_counted(_problem(SAMPLES / "out" / "job.json"), monkeypatch)
    assert calls == [400, handle.CHECK_FIRST, handle.CHECK_ITERATIONS - handle.CHECK_FIRST]
    held, check = checks[-1]
    assert check.iterations == handle.CHECK_ITERATIONS
    whole = inner(handle._released(held, [h.camera for h in holds5]), held, handle.default_options(),
                  handle.CHECK_ITERATIONS, [0])   # the check of 5 from the held minimum, in one go
    assert check.final_cost == whole.final_cost
    for a, b in zip(check.problem.cameras, whole.problem.cameras, strict=True):
        np.testing.assert_array_equal(a.values, b.values)
    assert [h.kept for h in holds5] == [h.kept for h in holds]
    assert sum(h.chi2_rise for h in holds5) > sum(h.chi2_rise for h in holds)
    assert abs(sol5.final_cost / sol.final_cost - 1) < 1e-9


def test_fisheye_beta_released_after_two_iterations(monkeypatch) -> None:
    """A fisheye lens (visgeom-style job, beta determined): after 2 iterations the rise is already far
    above its limit of 1, a release at any length; the check stops and the camera is solved free."""
    sol, refix, holds, calls = _solve_counted(_problem(FISHEYE), monkeypatch)
    assert calls[:2] == [400, handle.CHECK_FIRST] and len(calls) == 3   # held, check, free re-solve
    assert len(holds) == 1 and not holds[0].kept and holds[0].decided_by == "chi2"
    assert holds[0].chi2_rise > 10 * holds[0].chi2_limit
    assert not np.asarray(sol.problem.cameras[0].fixed, dtype=bool)[1]


@pytest.mark.parametrize("held, now, clear", [(0.0076, 0.0069, False), (0.0009, 0.00095, False),
                                              (0.0009, 0.0015, True), (0.05, 0.0499, True),
                                              (0.0009, 0.0008, True)])
def test_alpha_that_could_cross_its_bound_is_not_clear(held: float, now: float, clear: bool) -> None:
    """An alpha that, going on 10x as far as the check moved it, would cross the 1e-3 bound (where
    beta is held for having no effect) could be decided otherwise by more iterations: not clear.
    Moving away from the bound, or far from it, is clear."""
    problem = _problem(SAMPLES / "out" / "job.json")
    before = copy.deepcopy(problem)
    before.cameras[0].values = np.asarray(before.cameras[0].values, dtype=float).copy()
    problem.cameras[0].values = np.asarray(problem.cameras[0].values, dtype=float).copy()
    before.cameras[0].values[0], problem.cameras[0].values[0] = held, now
    assert handle._clear(problem, before, [0], [], set()) is clear


def test_unclear_check_keeps_to_the_iteration_limit(monkeypatch) -> None:
    """With max_iterations below CHECK_ITERATIONS the check that goes on stops at the limit, as a
    check of max_iterations from the held minimum would (2 + 1 of a limit of 3, not 2 + 3)."""
    import dataclasses

    monkeypatch.setattr(handle, "CHECK_MARGIN", float("inf"))
    opts = dataclasses.replace(handle.default_options(), max_iterations=3)
    _, _, _, calls = _solve_counted(_problem(SAMPLES / "out" / "job.json"), monkeypatch, opts)
    assert calls[:3] == [3, handle.CHECK_FIRST, 3 - handle.CHECK_FIRST]


@pytest.mark.parametrize("every_start", [False, True], ids=["first start", "every start"])
def test_result_counts_the_iterations_of_every_solve(monkeypatch, tmp_path, every_start) -> None:
    """result.convergence: ``iterations`` the final solve's, ``iterations_all`` every LM solve's the
    stage made (on the sample: the held solve and its 2-iteration check; with every start tried,
    those of both starts); the command's summary names both."""
    from pixart_cli.solve import stage
    from pixart_cli.solve.stage import run
    from tests.conftest import run_cli

    taken: list[int] = []
    inner = handle.solve

    def counted(p, o):
        sol = inner(p, o)
        taken.append(sol.iterations)
        return sol

    job_path = SAMPLES / "out" / "job.json"
    with monkeypatch.context() as m:
        m.setattr(handle, "solve", counted)
        if every_start:   # no start's residuals are good enough: the next one is tried too
            m.setattr(stage, "SIGMA2_RETRY", -1.0)
        result = run(json.loads(job_path.read_text()), job_path.parent)
    conv = result.convergence
    assert conv.iterations_all == sum(taken)
    if every_start:
        assert len(taken) == 4 and conv.iterations in (taken[0], taken[2])
        return
    assert len(taken) == 2 and conv.iterations == taken[0]
    assert conv.iterations_all == conv.iterations + handle.CHECK_FIRST
    out = run_cli(["solve", str(job_path), "-o", str(tmp_path / "r.json")])
    assert f"{conv.iterations} iterations ({conv.iterations_all} in all solves)" in out.output
