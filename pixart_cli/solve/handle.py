"""Solving with the weak intrinsic directions handled: EUCM beta held first where alpha and beta are
free and tested after by a short free check from the held minimum (only alpha*beta is determined at
the ceiling's field of view), else a probe solve; then one parameter held per entangled direction
(:mod:`.weak`), re-solved (docs/job_solve.md, "Solve").
Every hold, EUCM beta included, is kept only when the data's own noise explains what it costs
(:func:`pixart_cli.solve.weak.costly`); ``extra.hold_tests`` of the result says which test decided."""

from __future__ import annotations

import copy
import dataclasses
import logging

import numpy as np

from pixart_cli import progress
from pixart_cli.solve import diagnose, weak
from pixart_cli.solver import Problem, Solution, SolveOptions, solve

log = logging.getLogger(__name__)

PROBE_ITERATIONS = 60   # first solve: long enough to show the weak directions, then re-solve
CHECK_ITERATIONS = 5    # EUCM beta released from the held minimum: enough to show a beta the data see
CHECK_FIRST = 2         # a short check first: it decides when it decides clearly
CHECK_MARGIN = 10.0     # (every kept hold's rise 10x below its limit, see _clear)


def solve_handled(problem: Problem, options: SolveOptions | None
                  ) -> tuple[Solution, list[tuple[int, str]], list[weak.Hold]]:
    """Solve with the weak intrinsic directions handled: EUCM beta fixed where alpha sits at 0 (beta
    has no effect) or only alpha*beta looks determined and holding beta passes
    :func:`pixart_cli.solve.weak.costly` (``(camera, reason)`` pairs; :func:`_eucm_first`), then on every
    other camera one parameter held per entangled or unobservable intrinsic direction
    (:mod:`pixart_cli.solve.weak`) unless the projections show it (then released: ``kept`` False);
    re-solved when anything was held. ``problem`` is updated in place. The solution's
    ``extra["lm_iterations_all"]`` counts the LM iterations of every solve made here (probe, holds,
    the beta check, final; ``iterations`` is the final solve's)."""
    opts = options or default_options()
    tally = [0]
    with progress.task("solve", unit="iterations") as bar:
        if bar.shown and opts.progress is None:
            opts = dataclasses.replace(opts, progress=_Reporter(bar))
        sol, refix, holds = _solve_handled(problem, opts, tally)
    sol.extra["lm_iterations_all"] = tally[0]
    return sol, refix, holds


def _run(problem: Problem, opts: SolveOptions, tally: list[int]) -> Solution:
    """``solve``, its LM iterations added to ``tally[0]``."""
    sol = solve(problem, opts)
    tally[0] += sol.iterations
    return sol


def _solve_handled(problem: Problem, opts: SolveOptions, tally: list[int]
                   ) -> tuple[Solution, list[tuple[int, str]], list[weak.Hold]]:
    start = [np.asarray(c.values, dtype=float).copy() for c in problem.cameras]
    beta0 = [float(c.values[1]) if c.model == "eucm" else None for c in problem.cameras]
    probe = dataclasses.replace(opts, max_iterations=min(PROBE_ITERATIONS, opts.max_iterations))
    tentative = [k for k, c in enumerate(problem.cameras) if c.model == "eucm" and beta0[k] is not None
                 and not np.asarray(c.fixed, dtype=bool)[:2].any()]
    if tentative:
        sol, refix, holds = _eucm_first(problem, opts, tentative, beta0, tally)
    else:
        sol, refix, holds = _run(problem, probe, tally), [], []
    skip = {k for k, _ in refix} | {h.camera for h in holds}
    for _ in range(weak.MAX_ROUNDS):   # a direction may remain once another is held
        more = weak.plan(sol.problem, sol, start, skip=skip)
        if not more:
            break
        weak.apply(sol.problem, more)
        held = _run(sol.problem, probe, tally)
        bad = weak.costly(sol, held, more)   # the data measure these: the hold would bias the model
        if bad:
            weak.release(sol.problem, [h for h in more if h.camera in bad])
            skip |= bad
            held = _run(sol.problem, probe, tally)
        sol = held
        holds += more
    if not sol.success:   # else sol converged under the same stopping rules (the probe options
        sol = _run(sol.problem, opts, tally)   # differ only in max_iterations): no re-solve
    return sol, refix, holds


def _eucm_first(problem: Problem, opts: SolveOptions, tentative: list[int], beta0: list[float | None],
                tally: list[int]) -> tuple[Solution, list[tuple[int, str]], list[weak.Hold]]:
    """EUCM beta held first, tested after: the solve with beta held at its start on every EUCM
    camera with alpha and beta free (at the ceiling's field of view only alpha*beta is determined,
    and a free solve crawls along the alpha-beta valley for hundreds of steps), then the check: from
    that minimum, beta released for CHECK_FIRST LM iterations on the held solve's inliers (no
    rejection rounds: the hold test compares the same points); unless those already decide clearly
    (:func:`_clear`), the check of CHECK_ITERATIONS from the held minimum decides. Where the check shows alpha and beta
    entangled (:func:`pixart_cli.solve.diagnose.alpha_beta`) the hold is kept unless its chi-square
    rise over the check says the data see beta (:func:`pixart_cli.solve.weak.costly`); elsewhere
    beta is released and the camera solved free. Returns (solution, (camera, reason) pairs of the
    kept holds, the EUCM holds tested), the solution converged under the final holds."""
    for k in tentative:
        cam = problem.cameras[k]
        cam.fixed = np.asarray(cam.fixed, dtype=bool).copy()
        cam.fixed[1] = True
    held = _run(problem, opts, tally)
    first = min(CHECK_FIRST, CHECK_ITERATIONS, opts.max_iterations)
    check = _check(_released(held, tentative), held, opts, first, tally)
    candidates, ab, bad = _decide(check, held, beta0)
    if not _clear(check.problem, held.problem, tentative, ab, bad) and CHECK_ITERATIONS > first:
        # not clear: the whole check, CHECK_ITERATIONS from the held minimum; the short one's steps
        # are its first ones, so it goes on from there with LM's damping as it was (the same steps
        # as a check run that long from the start, to the bit; one that converged is the whole check)
        more = min(CHECK_ITERATIONS, opts.max_iterations) - check.iterations
        if check.status == "max_iterations" and more > 0:
            check = _go_on(check, held, opts, more, tally)
            candidates, ab, bad = _decide(check, held, beta0)
    refix = [(k, why) for k, why in candidates if why == "alpha_zero"]
    zero = {k for k, _ in refix}   # alpha at its bound: beta held for having no effect
    for h in ab:
        h.kept = h.camera not in bad
        log.info("camera %s: beta %s (%s test%s)", problem.cameras[h.camera].name,
                 "held" if h.kept else "left free", h.decided_by,
                 "" if h.chi2_rise is None else f", chi-square rise {h.chi2_rise:.1f} of {h.chi2_limit:g}")
    kept = {h.camera for h in ab if h.kept}
    refix += [(k, "alpha_beta") for k in sorted(kept)]
    if kept == set(tentative) and not zero:
        return held, refix, ab   # every hold kept: the held solve is the answer
    # A released beta starts from the check's free values (every point back in). With every hold
    # kept and only alpha at 0 to hold, the held minimum is the start: the check moved the kept
    # holds along their valleys (put back by apply_eucm only to first order), and alpha already sits
    # at its bound there (the 16-camera quarter hour's re-solve: 6 iterations -> 1, same minimum).
    if set(tentative) - kept - zero:
        final = check.problem
        for blk, hb in zip(final.blocks, held.problem.blocks, strict=True):
            blk.uv = hb.uv
    else:
        final = held.problem
    weak.apply_eucm(final, [h for h in ab if h.kept])
    for k in sorted(zero):   # alpha at its bound 0: a pinhole, beta does nothing; hold both
        cam = final.cameras[k]  # (left free, LM crawls along the bound for hundreds of steps)
        cam.fixed = np.asarray(cam.fixed, dtype=bool).copy()
        cam.fixed[:2] = True
        cam.values = np.asarray(cam.values, dtype=float).copy()
        cam.values[0] = 0.0
        cam.values[1] = beta0[k]
        log.info("camera %s: alpha at 0, beta held (no effect), re-solving", cam.name)
    return _run(final, opts, tally), refix, ab


def _released(held: Solution, tentative: list[int]) -> Problem:
    """A copy of the held solve's problem at its minimum with beta released on the ``tentative``
    cameras and the held solve's outliers masked (the check fits its inliers, no rejection)."""
    free_p = copy.deepcopy(held.problem)
    for k in tentative:
        free_p.cameras[k].fixed[1] = False
    for blk, mask in zip(free_p.blocks, held.outlier, strict=True):
        if np.any(mask):
            blk.uv = np.where(np.asarray(mask, dtype=bool)[:, None], np.nan, blk.uv)
    return free_p


def _check(problem: Problem, held: Solution, opts: SolveOptions, iterations: int, tally: list[int]
           ) -> Solution:
    """``iterations`` LM steps of ``problem`` (beta released, the held solve's outliers masked) without
    rejection rounds; its outliers are the held solve's (not in its fit)."""
    check = _run(problem, dataclasses.replace(opts, max_iterations=min(iterations, opts.max_iterations),
                                              outlier_rejection=False), tally)
    check.outlier = [np.asarray(o, dtype=bool).copy() for o in held.outlier]
    return check


def _go_on(check: Solution, held: Solution, opts: SolveOptions, iterations: int, tally: list[int]
           ) -> Solution:
    """``iterations`` more LM steps of a check (its problem is at its end, LM's damping state in
    ``extra["lm_state"]``): the check as if run that much longer from the start."""
    more = _check(check.problem, held, dataclasses.replace(opts, resume=check.extra["lm_state"]),
                  iterations, tally)
    more.iterations += check.iterations
    more.initial_cost = check.initial_cost
    more.seconds += check.seconds
    return more


def _decide(check: Solution, held: Solution, beta0: list[float | None]
            ) -> tuple[list[tuple[int, str]], list[weak.Hold], set[int]]:
    """From a check: the cameras whose beta must be held (:func:`diagnose.alpha_beta`), their
    holds with the chi-square test's figures, and the cameras whose hold the test releases."""
    candidates = diagnose.alpha_beta(check.problem, check)
    ab = weak.eucm_beta_holds(check, [k for k, why in candidates if why == "alpha_beta"], beta0)
    return candidates, ab, (weak.costly(check, held, ab) if ab else set())


def _clear(problem: Problem, held: Problem, tentative: list[int], ab: list[weak.Hold],
           released: set[int]) -> bool:
    """Whether a short check (its ``problem``, from the ``held`` one) already decides as a longer
    one would: every hold it keeps has a chi-square rise below its limit by CHECK_MARGIN (a rise
    only grows along the valley: 2-4.7x from 2 to 5 iterations on 7 lab and fisheye jobs; a rise
    above the limit, ``released``, is a release at any length), and no alpha could cross the bound
    where beta is held for having no effect going on CHECK_MARGIN times as far as it moved (it
    moved 1.6-5.4x as far in 5 iterations as in 2 on the samples, the 16-camera grid and a simulated 16-camera night)."""
    for h in ab:
        if h.camera not in released and not (h.chi2_rise is not None and h.chi2_limit is not None
                                              and h.chi2_rise * CHECK_MARGIN < h.chi2_limit):
            return False
    for k in tentative:
        a, a0 = float(problem.cameras[k].values[0]), float(held.cameras[k].values[0])
        ahead = a + CHECK_MARGIN * (a - a0)
        if min(a, ahead) < diagnose.ALPHA_ZERO <= max(a, ahead):
            return False
    return True


class _Reporter:
    """The solver's ``progress(iteration, cost, step=, damping=)`` on the solve's progress line:
    iterations over all the solves (probe, holds, final), the cost, its last relative decrease,
    the step norm and the LM damping."""

    def __init__(self, bar: progress.Task) -> None:
        self.bar, self.base, self.last_it = bar, 0, 0
        self.cost: float | None = None

    def __call__(self, iteration: int, cost: float, step: float | None = None,
                 damping: float | None = None) -> None:
        if iteration < self.last_it:      # the next solve starts
            self.base += self.last_it
        self.last_it = iteration
        drop = "" if not self.cost or self.cost <= 0 else f", decrease {(self.cost - cost) / self.cost:.1e}"
        more = "".join(f", {name} {v:.1e}" for name, v in (("step", step), ("damping", damping))
                       if v is not None and np.isfinite(v))
        self.cost = cost
        self.bar.update(self.base + iteration, status=f"cost {cost:.6g}{drop}{more}")


GLOBAL_STEP_SIGMA = 1e-3   # the stage stops once the cameras' steps are this small (SolveOptions)


def default_options() -> SolveOptions:
    """The solver options of the stage: directions count as unobservable only below an information
    ratio of 1e-12, so the reference frame anchored by loose pose priors keeps honest sigmas; up to
    400 iterations (each costs milliseconds; degenerate data converge slowly); converged once three
    steps in a row move the global parameters (cameras, poses) by less than 1e-3 of their sigma
    (``global_step_sigma``): on the 16-camera grid the last 30 of 60 iterations only let board poses
    slide along their mirror valleys, moving no intrinsic by more than 0.006 of its sigma."""
    return SolveOptions(null_ratio=1e-12, max_iterations=400, global_step_sigma=GLOBAL_STEP_SIGMA)
