"""``pixart solve``: a visgeom job to a calibration :class:`Result` (docs/job_solve.md).

parse (solve.jobio, solve.images) -> initialise (solve.init: PnP with mirror choice, spanning tree)
-> Problem (solve.build) -> ``pixart_cli.solver.solve`` -> weak directions handled (EUCM beta fixed
and re-solved where only alpha*beta is determined; on any model one parameter held per intrinsic
direction that is flat in the image, solve.weak) -> Result with gates, warnings, residuals.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
from pathlib import Path
from typing import Any

import numpy as np

from pixart_cli.errors import SolveFailed, UsageError
from pixart_cli.models.base import InputFile
from pixart_cli.models.result import (
    Result,
)
from pixart_cli.solve import gates as gatesmod
from pixart_cli.solve import handle, mirrors, weak
from pixart_cli.solve.build import Mapping, build_problem
from pixart_cli.solve.handle import solve_handled
from pixart_cli.solve.init import starts
from pixart_cli.solve.jobio import ParsedJob, parse
from pixart_cli.solve.marks import fix_frame
from pixart_cli.solve.marks import result_warnings as marks_warnings
from pixart_cli.solve.result import GATES, SIGMA2_RETRY, assemble, finish_verdict
from pixart_cli.solver import Solution, SolveOptions
from pixart_cli.solver.losses import LOSSES

log = logging.getLogger(__name__)



def run(job: dict, job_dir: Path, *, max_rms_px: float | None = None, cross_validate: bool = False,
        argv: list[str] | None = None, inputs: list[InputFile] | None = None, name: str = "job",
        loss: str | None = None, options: SolveOptions | None = None, outlier_sigma: float | None = None,
        **gates: Any) -> Result:
    """Solve a visgeom job. ``gates``: min_observations (per camera, default 3), max_camera_rms_px,
    max_position_sigma_m, and those of solve.gates (max_outlier_fraction, max_prior_sigma,
    max_noise_ratio, max_crossval_ratio, max_frame_sigma, max_prior_rotation_rad; None switches one
    off). Relative paths in the job resolve against ``job_dir``, then the cwd.
    ``outlier_sigma`` K: reject points whose studentized residual exceeds K sigma (0 = no rejection;
    None = the solver's default, 5). Raises InvalidInput / UnsupportedInput (3) for bad jobs, SolveFailed (4) when nothing can be
    solved; a solved result that fails a gate is returned with ``verdict.status == "rejected"``."""
    unknown = set(gates) - set(GATES)
    if unknown:
        raise UsageError(f"unknown gate {sorted(unknown)[0]!r}, choose from {', '.join(GATES)}")
    mo = gates.get("min_observations")
    if mo is not None and (isinstance(mo, bool) or not isinstance(mo, int | np.integer) or mo < 0):
        raise UsageError(f"--min-observations: expected a whole number >= 0, got {mo!r}")
    if outlier_sigma is not None:
        if not (isinstance(outlier_sigma, int | float) and np.isfinite(outlier_sigma) and outlier_sigma >= 0):
            raise UsageError(f"--outlier-sigma: expected a number >= 0 (0 = off), got {outlier_sigma!r}")
        options = dataclasses.replace(options or handle.default_options(), outlier_sigma=float(outlier_sigma))
    pj = parse(job, Path(job_dir), name)
    if loss is not None:
        if loss not in LOSSES:
            raise UsageError(f"--loss: unknown loss {loss!r}, choose from {', '.join(LOSSES)}")
        pj.loss = loss
    values = [c.values.copy() for c in pj.cams]
    fixed = [c.fixed.copy() for c in pj.cams]
    notes: list[tuple[int, str]] = []
    for k, c in enumerate(pj.cams):   # alpha held at 0: beta has no effect at all
        if c.model == "eucm" and fixed[k][0] and values[k][0] < 1e-3 and not fixed[k][1]:
            fixed[k][1] = True
            notes.append((k, "alpha_zero"))
    tried = starts(pj, values)
    best: tuple[Solution, list[tuple[int, str]], Mapping, str, list[weak.Hold]] | None = None
    lm_all = 0   # LM iterations of every solve made (result.convergence.iterations_all)
    for label, poses, seq_T in tried:
        problem, mp = build_problem(pj, values, fixed, poses, seq_T)
        if not problem.blocks:
            raise SolveFailed(f"{name}: no observation could be initialised (PnP failed everywhere)")
        sol_k, refix_k, holds_k = solve_handled(problem, options)
        lm_all += sol_k.extra["lm_iterations_all"]
        log.info("start from %s: final cost %.6g, sigma2 %.3g", label, sol_k.final_cost, sol_k.sigma2)
        if best is None or sol_k.final_cost < best[0].final_cost:
            best = (sol_k, refix_k, mp, label, holds_k)
        if not sol_k.sigma2 > SIGMA2_RETRY:   # residuals at the stated noise: no other start needed
            break
    assert best is not None
    sol, refixed, mp, _, holds = best
    flips = mirrors.better_mirrors(pj, sol, mp)   # boards left on the wrong IPPE mirror: re-solve
    if flips:
        vals, poses, seq_T = mirrors.restart(pj, sol, mp, flips, values)
        problem, mp2 = build_problem(pj, vals, fixed, poses, seq_T)
        sol2, refix2, holds2 = solve_handled(problem, options)
        lm_all += sol2.extra["lm_iterations_all"]
        log.info("re-solved with %d boards on their other mirror: %d -> %d outliers",
                 sum(map(len, flips.values())), sol.n_outliers, sol2.n_outliers)
        if sol2.n_outliers < sol.n_outliers:
            sol, refixed, mp, holds = sol2, refix2, mp2, holds2
    fix_frame(pj, sol, mp)   # marked floor points: the frame's x, y, yaw onto them (solve/marks.py)
    inv = {v: k for k, v in mp.cam.items()}
    notes += [(inv[k], why) for k, why in refixed]
    result = assemble(pj, sol, mp, notes, max_rms_px=max_rms_px, gates=gates, argv=argv,
                      inputs=_inputs(pj, inputs), holds=holds,
                      iterations_all=lm_all)
    result.warnings += marks_warnings(sol)
    if cross_validate:
        result.cross_validation = _cross_validate(pj, sol, mp, options)
        result.verdict.gates += gatesmod.crossval_gate(result.cross_validation, gates)
        finish_verdict(result.verdict)
    return result


def _inputs(pj: ParsedJob, given: list[InputFile] | None) -> list[InputFile]:
    """The given inputs plus every data file and image the job read, with their SHA-256."""
    from pixart_cli import io

    out = list(given or [])
    seen = {i.path for i in out}
    for b in pj.blocks:
        for f in b.files:
            if f not in seen:
                seen.add(f)
                out.append(InputFile(path=f, sha256=io.sha256_file(f)))
    return out


def solved_job(result: Result) -> dict[str, Any]:
    """The job of ``result`` with every value replaced by the solved one (cameras' intrinsics,
    global transforms, sequence values per index)."""
    if result.job is None:
        raise SolveFailed("result has no embedded job")
    return copy.deepcopy(result.job)


def _cross_validate(pj: ParsedJob, sol: Solution, mp: Mapping,
                    options: SolveOptions | None) -> dict[str, Any]:
    """Solve even and odd presses apart (from the full solution's values) and compare (crossval
    imported here: only with --cross-validate)."""
    from pixart_cli.solve.crossval import compare_halves

    return compare_halves(pj, sol, mp, options)
