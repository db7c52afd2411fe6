"""Solving with the weak intrinsic directions handled: a probe solve, EUCM beta held where only
alpha*beta is determined, one parameter held per entangled direction (:mod:`.weak`), re-solved."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from pixart_cli.solve import diagnose, weak
from pixart_cli.solver import Problem, Solution, SolveOptions, solve

log = logging.getLogger(__name__)

PROBE_ITERATIONS = 60   # first solve: long enough to show the weak directions, then re-solve


def solve_handled(problem: Problem, options: SolveOptions | None
                  ) -> tuple[Solution, list[tuple[int, str]], list[weak.Hold]]:
    """Solve with the weak intrinsic directions handled: a probe solve, then EUCM beta fixed where
    only alpha*beta (or nothing of beta) is determined (``(camera, reason)`` pairs), then on every
    other camera one parameter held per entangled or unobservable intrinsic direction
    (:mod:`pixart_cli.solve.weak`) unless the projections show it (then released: ``kept`` False);
    re-solved when anything was held. ``problem`` is updated in place."""
    opts = options or default_options()
    start = [np.asarray(c.values, dtype=float).copy() for c in problem.cameras]
    beta0 = [float(c.values[1]) if c.model == "eucm" else None for c in problem.cameras]
    probe = dataclasses.replace(opts, max_iterations=min(PROBE_ITERATIONS, opts.max_iterations))
    sol = solve(problem, probe)
    refix = diagnose.alpha_beta(sol.problem, sol)
    for k, why in refix:
        cam = sol.problem.cameras[k]
        cam.fixed = np.asarray(cam.fixed, dtype=bool).copy()
        cam.values = np.asarray(cam.values, dtype=float).copy()
        cam.fixed[1] = True
        b0 = beta0[k]
        if why == "alpha_zero":   # alpha at its bound 0: a pinhole, beta does nothing; hold both
            cam.fixed[0] = True   # (left free, LM crawls along the bound for hundreds of steps)
            cam.values[0] = 0.0
            if b0 is not None:
                cam.values[1] = b0
        elif b0 is not None:      # back to the start beta, same alpha*beta
            cam.values[0] = float(np.clip(cam.values[0] * cam.values[1] / b0, 0.0, 1.0))
            cam.values[1] = b0
        log.info("camera %s: beta fixed (%s), re-solving", cam.name, why)
    skip = {k for k, _ in refix}
    holds: list[weak.Hold] = []
    resolved = False   # sol is the solution of the current holds
    for _ in range(weak.MAX_ROUNDS):   # a direction may remain once another is held
        more = weak.plan(sol.problem, sol, start, skip=skip)
        if not more:
            break
        weak.apply(sol.problem, more)
        held = solve(sol.problem, probe)
        bad = weak.costly(sol, held, more)   # the data measure these: the hold would bias the model
        if bad:
            weak.release(sol.problem, [h for h in more if h.camera in bad])
            skip |= bad
            held = solve(sol.problem, probe)
        sol, resolved = held, True
        holds += more
    if refix or resolved or not sol.success:
        sol = solve(sol.problem, opts)
    return sol, refix, holds


def default_options() -> SolveOptions:
    """The solver options of the stage: directions count as unobservable only below an information
    ratio of 1e-12, so the reference frame anchored by loose pose priors keeps honest sigmas; up to
    400 iterations (each costs milliseconds; degenerate data converge slowly)."""
    return SolveOptions(null_ratio=1e-12, max_iterations=400)
