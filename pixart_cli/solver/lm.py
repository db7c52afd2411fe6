"""Levenberg-Marquardt with the Schur complement on board frames, robust IRLS weights, projected
bounds and iterative outlier rejection by studentized residuals (:mod:`outliers`, docs/solver.md)."""

from __future__ import annotations

import inspect
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from pixart_cli.solver import robust
from pixart_cli.solver.covariance import covariance_and_observability
from pixart_cli.solver.evaluation import Evaluation, point_weights
from pixart_cli.solver.evaluation import evaluate as _evaluate
from pixart_cli.solver.layout import Layout, State
from pixart_cli.solver.normal import NormalEquations, assemble
from pixart_cli.solver.outliers import find_outliers, per_camera
from pixart_cli.solver.problem import Problem, Solution, SolveOptions

log = logging.getLogger(__name__)

MAX_DAMPING = 1e16
# smallest factor the damping shrinks by after a good step (Nielsen uses 1/3); ill-conditioned
# directions (a rig-wide focal/scale trade at ratio ~1e-8) need a damping well below their
# eigenvalue ratio before LM moves along them, so shrink faster
LAMBDA_SHRINK = 0.1
# least squares (linear loss) starts near Gauss-Newton: the lab's 4-point boards make every board
# pose's depth and tilt weakly determined (eigenvalue ratios ~1e-6 of their diagonal), and a
# Marquardt damping of 1e-3 there takes ~10 extra iterations to shrink away; robust losses are
# not convex and keep the cautious ``SolveOptions.initial_damping``
LINEAR_INITIAL_DAMPING = 1e-6
LINE_SEARCH = True
# a stall (no decreasing step at any damping) counts as converged when the largest gradient cosine
# |g_i| / sqrt(H_ii 2 cost) is below this
STALL_GTOL = 1e-4
GLOBAL_STEPS = 3      # SolveOptions.global_step_sigma: this many small global steps in a row,
GLOBAL_STEP_DAMPING = 1e-6   # each taken at a damping this small (a damped step is short because
#                              the damping shortens it, as along a valley LM crawls through, not
#                              because the minimum is near)
# the Cauchy pre-round only removes gross outliers (at this many times the threshold): its fit is
# not the least-squares one, and a point it flags on a frame left without redundancy stays out
# (outliers._undetermined), so the threshold proper is applied only to least-squares fits
PRE_ROUND_FACTOR = 2.0


@dataclass
class LMResult:
    ev: Evaluation
    status: str
    message: str
    success: bool
    iterations: int
    initial_cost: float
    damping: tuple[float, float, int] = (0.0, 2.0, 0)   # (lambda, nu, small global steps) at the end


def _frozen(layout: Layout, st: State, gg: np.ndarray, Hdiag: np.ndarray) -> np.ndarray:
    """Global parameters held for this step: at a bound with the descent direction pointing out,
    or without any information."""
    F = layout.n_global
    fr = Hdiag <= 0.0
    if not F:
        return fr
    x = np.zeros(F)
    for c, free in enumerate(layout.cam_free):
        o = layout.cam_offset[c]
        x[o:o + len(free)] = st.values[c][free]
    lo, hi = layout.lower_arr, layout.upper_arr
    fr |= (x <= lo) & (gg > 0)
    fr |= (x >= hi) & (gg < 0)
    return fr


def _x_norm(layout: Layout, st: State) -> float:
    """Size of the current point for the xtol test: free intrinsics and translations, plus one
    radian per rotation (a documented stand-in for the size of a rotation)."""
    s = 0.0
    for c, free in enumerate(layout.cam_free):
        s += float(np.sum(st.values[c][free] ** 2))
    for i, o in enumerate(layout.pose_offset):
        if o >= 0:
            s += float(np.sum(st.T[i][:3, 3] ** 2)) + 3.0
    for k, dof in enumerate(layout.seq_dof):
        if dof:
            t = st.seqT[k][layout.seq_free[k], :3, 3]
            s += float(np.sum(t**2)) + (3.0 if dof == 6 else 1.0) * len(t)
    return float(np.sqrt(s))


def progress_caller(cb: Callable[..., None] | None
                    ) -> Callable[[int, float, float, float], None] | None:
    """``SolveOptions.progress`` as a function of (iteration, cost, step, damping): a callback
    that takes keywords ``step`` and ``damping`` (or ``**kwargs``) gets them, one of the original
    form ``(iteration, cost)`` gets only those two (backwards compatible)."""
    if cb is None:
        return None
    try:
        params = inspect.signature(cb).parameters.values()
    except (TypeError, ValueError):      # pragma: no cover - builtins without a signature
        params = []   # type: ignore[assignment]
    names = {p.name for p in params}
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params) or {"step", "damping"} <= names:
        def full(it: int, cost: float, step: float, lam: float) -> None:
            cb(it, cost, step=step, damping=lam)
        return full

    def short(it: int, cost: float, step: float, lam: float) -> None:
        cb(it, cost)
    return short


def run_lm(layout: Layout, st: State, active: list[np.ndarray], options: SolveOptions,
           it0: int = 0, ev0: Evaluation | None = None,
           resume: tuple[float, float, int] | None = None) -> LMResult:
    """Levenberg-Marquardt from ``st`` with points ``active`` (per block (M,) bool); ``ev0`` its
    evaluation (with Jacobians, under the problem's current loss) when already known; ``resume``:
    the damping state (lambda, nu, small global steps in a row) an earlier run ended with at
    ``st`` (:attr:`LMResult.damping`), to go on as that run would have."""
    p = layout.problem
    ev = ev0 if ev0 is not None else _evaluate(layout, st, active)
    initial = ev.cost
    lam = float(options.initial_damping)
    line_search = False
    if p.loss == "linear":
        lam = min(lam, LINEAR_INITIAL_DAMPING)
        line_search = LINE_SEARCH
    nu = 2.0
    small = 0
    if resume is not None:
        lam, nu, small = float(resume[0]), float(resume[1]), int(resume[2])
    status, message, success = "max_iterations", "maximum number of iterations reached", False
    it = 0
    if not np.isfinite(ev.cost):
        return LMResult(ev, "failed", "initial cost is not finite", False, 0, initial, (lam, nu, small))
    ne: NormalEquations | None = None
    report = progress_caller(options.progress)
    while it < options.max_iterations:
        w = point_weights(p, ev, active)
        ne = assemble(layout, ev.blocks, w, ev.prior, ev.groups)
        g = np.concatenate(ne.gradient_parts())
        Hd = np.concatenate(ne.diag_parts())
        frozen = _frozen(layout, ev.st, ne.gg, np.diag(ne.Hgg))
        free_all = np.concatenate([~frozen, np.ones(len(g) - len(frozen), dtype=bool)])
        if ev.cost <= 0.0:
            status, message, success = "converged_zero", "cost is zero", True
            break
        gnorm = np.abs(g) / np.sqrt(np.maximum(Hd, 1e-300) * 2.0 * ev.cost)
        gnorm = np.where(free_all & (Hd > 0), gnorm, 0.0)
        if gnorm.size == 0 or float(np.max(gnorm)) <= options.gtol:
            status, message, success = "converged_gtol", "gradient below gtol", True
            break
        accepted = False
        searched = False
        while not accepted:
            hg, hbs, pred = ne.solve(lam, frozen)
            step_lam = lam
            new_st = layout.retract(ev.st, hg, hbs)
            new = _evaluate(layout, new_st, active)
            ok = np.isfinite(new.cost) and new.n_valid >= ev.n_valid and new.cost < ev.cost
            if not ok and not searched and line_search:
                # the first rejected step of an iteration: try half of it before raising the
                # damping (a weak direction the quadratic model overshoots along leaves the step
                # unchanged until lambda is ~1e8 larger: 7 rejections on the 16-camera lab)
                searched = True
                gh, dh = ne.last_step_terms
                hg, hbs = 0.5 * hg, [None if h is None else 0.5 * h for h in hbs]
                pred = -0.5 * gh + 0.125 * (gh + dh)
                new_st = layout.retract(ev.st, hg, hbs)
                new = _evaluate(layout, new_st, active)
                ok = np.isfinite(new.cost) and new.n_valid >= ev.n_valid and new.cost < ev.cost
            if ok:
                accepted = True
                rho = (ev.cost - new.cost) / pred if pred > 0 else 0.0
                lam *= max(LAMBDA_SHRINK, 1.0 - (2.0 * rho - 1.0) ** 3)
                lam = max(lam, 1e-15)
                nu = 2.0
            else:
                lam *= nu
                nu *= 2.0
                if lam > MAX_DAMPING:
                    break
        it += 1
        if not accepted:
            if float(np.max(gnorm)) < STALL_GTOL:
                status, success = "converged_stall", True
                message = "no step decreases the cost (minimum reached to machine precision)"
            else:
                status, success = "stalled", False
                message = (f"no step decreases the cost although the gradient is not small "
                           f"(largest cosine {float(np.max(gnorm)):.2g})")
            break
        dcost = ev.cost - new.cost
        step = float(np.sqrt(hg @ hg + sum(float(np.sum(h * h)) for h in hbs if h is not None)))
        xnorm = _x_norm(layout, ev.st)
        ev = new
        if report is not None:
            report(it0 + it, ev.cost, step, lam)
        log.debug("LM iteration %d: cost %.6g lambda %.3g step %.3g", it0 + it, ev.cost, lam, step)
        if options.global_step_sigma is not None and layout.n_global:
            small = (small + 1 if step_lam <= GLOBAL_STEP_DAMPING
                     and _global_step_small(layout, ne, ev, options.global_step_sigma) else 0)
            if small >= GLOBAL_STEPS:
                status, success = "converged_global", True
                message = (f"{GLOBAL_STEPS} steps in a row moved the global parameters by less than "
                           f"{options.global_step_sigma:g} of their sigma")
                break
        if dcost <= options.ftol * ev.cost:
            status, message, success = "converged_ftol", "relative cost decrease below ftol", True
            break
        if step <= options.xtol * (xnorm + options.xtol):
            status, message, success = "converged_xtol", "relative step below xtol", True
            break
    return LMResult(ev, status, message, success, it, initial, (lam, nu, small))


def _global_step_small(layout: Layout, ne: NormalEquations, ev: Evaluation, tol: float) -> bool:
    """Whether the last step moved the global parameters by less than ``tol`` of their joint sigma:
    ``h_g S h_g`` (S the reduced matrix, the inverse of the globals' marginal covariance up to the
    variance factor) over the variance factor ``2 cost / (residuals - unknowns)``, below ``tol^2``."""
    dof = 2 * ev.n_valid + len(ev.prior.r) - layout.n_global - layout.n_board
    if dof <= 0 or not ev.cost > 0:
        return False
    return ne.last_global_q / (2.0 * ev.cost / dof) < tol * tol


def solve(problem: Problem, options: SolveOptions | None = None) -> Solution:
    """Solve ``problem`` in place (its values/T are set to the solution) and return a Solution.

    BLAS runs single-threaded inside (threadpoolctl, when installed): the matrices are small and
    multi-threaded BLAS on a loaded machine is many times slower than one thread. The controller
    that finds the BLAS libraries is made once (finding them costs ~0.3 ms per call)."""
    _tune_allocator()
    ctl = _blas_controller()
    if ctl is None:   # pragma: no cover - optional
        return _solve(problem, options)
    with ctl.limit(limits=1, user_api="blas"):
        return _solve(problem, options)


_CONTROLLER: list[Any] = []
_ALLOCATOR: list[bool] = []
# glibc malloc: arrays up to this size come from the heap (not a fresh mmap each), and freed heap
# memory is given back to the system only beyond this much at the top
MMAP_THRESHOLD = 32 << 20
TRIM_THRESHOLD = 64 << 20


def _tune_allocator() -> None:
    """Keep the solver's temporaries in memory the process already has (once per process, glibc
    only, and not when the environment sets malloc's thresholds itself).

    An iteration allocates and frees tens of arrays of 0.1-2 MB. By default glibc serves the
    larger ones with a fresh mmap and returns the heap's top to the system once 2x that is free,
    so every iteration page-faults its temporaries in again: on a 4-camera 10x7 chessboard
    (7,280 points) that was ~40 % of the residual evaluation and the normal-equation assembly
    (``mallopt`` of M_MMAP_THRESHOLD and M_TRIM_THRESHOLD; the process keeps at most
    TRIM_THRESHOLD of freed memory)."""
    if _ALLOCATOR:
        return
    _ALLOCATOR.append(True)
    if any(k in os.environ for k in ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_",
                                     "GLIBC_TUNABLES")):
        return
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
        libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)
        libc.mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD)
    except (OSError, AttributeError):   # pragma: no cover - not glibc
        pass


def _blas_controller() -> Any:
    """threadpoolctl's controller of the loaded BLAS libraries (None without threadpoolctl)."""
    if not _CONTROLLER:
        try:
            from threadpoolctl import ThreadpoolController
            _CONTROLLER.append(ThreadpoolController())
        except ImportError:   # pragma: no cover - optional
            _CONTROLLER.append(None)
    return _CONTROLLER[0]


def _solve(problem: Problem, options: SolveOptions | None = None) -> Solution:
    options = options or SolveOptions()
    if problem.loss not in robust.LOSSES:
        raise ValueError(f"unknown loss {problem.loss!r}, choose one of {', '.join(robust.LOSSES)}")
    if options.resume is not None and options.outlier_rejection:
        # the rejection rounds (and a linear loss's Cauchy pre-round) are no prefix of a longer solve
        raise ValueError("SolveOptions.resume needs outlier_rejection=False")
    t0 = time.perf_counter()
    layout = Layout(problem)
    st = layout.initial_state()
    used = [b.used.copy() for b in layout.blocks]
    ev0 = None
    if _pre_round(problem, options):   # the first LM run is under another loss
        initial_cost = _evaluate(layout, st, used, jac=False).cost
    else:                              # the first LM run starts from this very evaluation
        ev0 = _evaluate(layout, st, used)
        initial_cost = ev0.cost
    rr = _rejection_rounds(layout, st, used, options, ev0)
    assert initial_cost is not None
    return _solution(layout, rr, used, options, float(initial_cost), t0)


@dataclass
class _Rounds:
    """The outcome of the LM runs with outlier rejection: the last run, its state, the outliers
    (per block (M,) bool), the rejection rounds counted and the LM iterations of all runs."""
    res: LMResult
    st: State
    outlier: list[np.ndarray]
    rounds: int
    iterations: int


def _pre_round(problem: Problem, options: SolveOptions) -> bool:
    """Whether the rejection rounds start with a Cauchy pre-round (see :func:`_rejection_rounds`)."""
    return bool(options.outlier_rejection and options.outlier_sigma > 0
                and problem.loss == "linear")


def _rejection_rounds(layout: Layout, st: State, used: list[np.ndarray], options: SolveOptions,
                      ev0: Evaluation | None = None) -> _Rounds:
    """LM, then (with rejection on) outlier rounds until the outliers repeat or
    ``max_outlier_rounds``; each round restarts from the previous solution. ``ev0``: the
    evaluation at ``st`` of all ``used`` points under the problem's loss, for the first run."""
    problem = layout.problem
    outlier = [np.zeros_like(u) for u in used]
    total_it = 0
    rounds = 0
    res: LMResult | None = None
    user_loss = problem.loss
    # with rejection on, a linear problem is first solved under the Cauchy loss (same scale) so
    # that gross outliers neither drag the fit nor inflate the robust scale; that round's outliers
    # start the rejection rounds, which (like the final solve) use the problem's own loss
    rejecting = options.outlier_rejection and options.outlier_sigma > 0
    pre_round = _pre_round(problem, options)
    while True:
        active = [u & ~o for u, o in zip(used, outlier, strict=True)]
        round_loss = "cauchy" if pre_round else user_loss
        problem.loss = round_loss
        try:
            res = run_lm(layout, st, active, options, total_it, ev0,
                         options.resume if res is None else None)
            ev0 = None
        finally:
            problem.loss = user_loss
        total_it += res.iterations
        st = res.ev.st
        if not rejecting:
            break
        if pre_round:
            pre_round = False
            problem.loss = round_loss          # the pre-round's IRLS weights weigh its leverages
            try:
                outlier = _drop_bare_frames(layout, used, find_outliers(
                    layout, res.ev, used, active, PRE_ROUND_FACTOR * options.outlier_sigma))
            finally:
                problem.loss = user_loss
            continue
        if rounds >= options.max_outlier_rounds:
            break
        new_out = _drop_bare_frames(layout, used, find_outliers(
            layout, res.ev, used, active, options.outlier_sigma))
        if all(np.array_equal(a, b) for a, b in zip(new_out, outlier, strict=True)):
            break
        rounds += 1
        log.info("outlier round %d: %d outliers", rounds, sum(int(o.sum()) for o in new_out))
        outlier = new_out
    assert res is not None
    return _Rounds(res, st, outlier, rounds, total_it)


def _pixel_residuals(problem: Problem, ev: Evaluation) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per block the residuals in pixels (whitened residuals times the point sigma; 0 where the
    sigma is not a positive number) and the mask of points with a valid projection."""
    residuals = []
    valid = []
    for b, e in enumerate(ev.blocks):
        sig = np.asarray(problem.blocks[b].sigma, dtype=float)
        r = e.r * np.where(np.isfinite(sig) & (sig > 0), sig, 0.0)[:, None]
        residuals.append(r)
        valid.append(e.valid.copy())
    return residuals, valid


def _solution(layout: Layout, rr: _Rounds, used: list[np.ndarray], options: SolveOptions,
              initial_cost: float, t0: float) -> Solution:
    """The Solution of the final LM run: the solved values written back into the problem,
    residuals, covariance and observability (when asked for), outliers and counts."""
    problem = layout.problem
    res, st, outlier = rr.res, rr.st, rr.outlier
    ev = res.ev
    active = [u & ~o for u, o in zip(used, outlier, strict=True)]
    layout.write_back(st)
    residuals, valid = _pixel_residuals(problem, ev)
    cov = covariance_and_observability(layout, ev, active, options) if options.compute_covariance \
        else None
    seconds = time.perf_counter() - t0
    names = list(layout.names)
    F = layout.n_global
    m_res = 2 * ev.n_valid + len(ev.prior.r)
    n_free = F + layout.n_board
    sol = Solution(
        problem=problem, success=res.success, status=res.status, message=res.message,
        iterations=rr.iterations, initial_cost=initial_cost, final_cost=float(ev.cost),
        seconds=seconds, residuals=residuals, valid=valid, outlier=outlier,
        sigma2=cov.sigma2 if cov else float("nan"), param_names=names,
        covariance=cov.covariance if cov else np.full((F, F), np.nan),
        weak_directions=cov.weak if cov else [], outlier_rounds=rr.rounds,
        n_residuals=m_res, n_free=n_free,
        n_outliers=int(sum(int(o.sum()) for o in outlier)),
        outliers_per_camera=per_camera(problem, outlier),
        extra={"dropped_frames": {problem.sequences[s].name: fr.tolist()
                                  for s, fr in enumerate(layout.dropped_frames) if len(fr)},
               "at_bound": _at_bound(layout, st),
               "unobservable": cov.unobservable if cov else [],
               "lm_state": res.damping},
    )
    log.info("solve: %s after %d iterations, cost %.6g -> %.6g, %.3f s", res.status, rr.iterations,
             initial_cost, ev.cost, seconds)
    return sol


def _drop_bare_frames(layout: Layout, used: list[np.ndarray], outlier: list[np.ndarray]
                      ) -> list[np.ndarray]:
    """Outliers (per block (M,) bool) extended to every point of a board frame that rejection
    left without redundancy (at most dof residuals: 3 points of a 6-DoF frame). Such a frame
    absorbs its residuals exactly, so it carries no information on the global parameters (its
    Schur contribution is zero), but its pose is barely determined and strongly nonlinear: LM
    then crawls at high damping for hundreds of iterations (lab seed 22, docs/solver.md)."""
    p = layout.problem
    kept = [np.zeros(n, dtype=np.int64) for n in layout.seq_nfree]
    lost = [np.zeros(n, dtype=bool) for n in layout.seq_nfree]
    for j, (bi, u, o) in enumerate(zip(layout.blocks, used, outlier, strict=True)):
        s = p.blocks[j].seq
        if not layout.seq_dof[s]:
            continue
        m = u & (bi.bidx >= 0)
        np.add.at(kept[s], bi.bidx[m & ~o], 1)
        lost[s][bi.bidx[m & o]] = True
    bare = [lost[s] & (2 * kept[s] <= layout.seq_dof[s]) for s in range(len(kept))]
    if not any(b.any() for b in bare):
        return outlier
    out = []
    for j, (bi, u, o) in enumerate(zip(layout.blocks, used, outlier, strict=True)):
        s = p.blocks[j].seq
        if layout.seq_dof[s]:
            idx = np.where(bi.bidx >= 0, bi.bidx, 0)
            o = o | (u & (bi.bidx >= 0) & bare[s][idx])
        out.append(o)
    log.info("%d board frames left without redundancy by the outlier rejection: all their points "
             "rejected", sum(int(b.sum()) for b in bare))
    return out


def _at_bound(layout: Layout, st: State) -> list[str]:
    out = []
    for c, free in enumerate(layout.cam_free):
        lo, hi = layout.models[c].bounds()
        o = layout.cam_offset[c]
        for k, j in enumerate(free):
            v = st.values[c][j]
            if v <= lo[j] or v >= hi[j]:
                out.append(layout.names[o + k])
    return out
