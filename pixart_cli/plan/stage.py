"""``pixart plan``: the next presses that most reduce a target (docs/plan.md).

``run(rig, calib=None, *, heights_m=None, n=20, noise_px=None, sets=None, target_spec=None) ->
(Plan, PlanState)``. The state of knowledge is the joint covariance ``C`` of every camera's
intrinsics and pose (plan/prior.py): the calibration's (``result.json`` ``extra.localisation``) or,
without one, the rig's priors plus the information of the presses of ``sets``. The target
(plan/targets.py) is by default the p95 over the seen floor of the single-camera localisation sigma
(calibration part, after the x, y, yaw alignment the floor cannot fix; solver/locsigma.py) at each
height, the worst height counting. Greedy: at each step the candidate press (plan/info.py) with the
largest drop ``tr(S dC)`` of the target's quadratic form (for the default: a sum of the grid's
variances weighted by the current variances, so the worst places count most) is taken and ``C``
updated by Woodbury with its information; the figures are then recomputed exactly.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from pixart_cli.errors import InvalidInput
from pixart_cli.models.plan import Plan, PlanPredicted, PlanPress, PlanTarget
from pixart_cli.models.result import Result
from pixart_cli.models.rig import Rig
from pixart_cli.models.sets import Sets
from pixart_cli.plan import info, prior, targets
from pixart_cli.plan.targets import target
from pixart_cli.solver import locsigma as ls

log = logging.getLogger(__name__)

GRID_STEP_M = 0.1
CHUNK = 1000   # candidates per block of the greedy evaluation (bounds the memory)


@dataclass
class PlanState:
    """The cameras, the free parameters (mask over the joint layout), the covariance over them
    before (``C0``) and after (``C``) the plan, the objective rows per height, the candidates, the
    target, and the presses already made (``made``, from ``--sets``)."""

    cams: list[ls.LocCamera]
    free: np.ndarray
    C0: np.ndarray
    C: np.ndarray
    heights: list[float]
    rows: list[tuple[np.ndarray, np.ndarray]]   # per height: (grid xy (R, 2), A (R, 2, nf))
    cand: info.Candidates
    noise_px: float
    goal: targets.Target
    made: info.Candidates | None = None
    start: str = "rig priors"
    _A2: np.ndarray | None = field(default=None, repr=False)

    @property
    def A2(self) -> np.ndarray:
        """Every height's rows stacked (2R, nf): one row per coordinate of a grid point."""
        if self._A2 is None:
            A = np.concatenate([A for _, A in self.rows])
            self._A2 = A.reshape(-1, A.shape[-1])
        return self._A2


def objective_rows(cams: list[ls.LocCamera], heights: list[float], free: np.ndarray,
                   step_m: float = GRID_STEP_M) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per height: the seen grid points (R, 2) and their aligned single-camera Jacobians
    (R, 2, nf) over the free parameters."""
    out = []
    for h in heights:
        grid = ls.floor_grid(cams, h, step_m)
        parts, _, _ = ls.aligned_jacobians(cams, grid, h)
        xy = np.concatenate([grid[ok, :2] for ok, _, _ in parts])
        A = np.concatenate([J for _, J, _ in parts])[:, :, free]
        out.append((xy, A))
    return out


def prepare(rig: Rig, calib: Result | None, heights_m: list[float] | None = None,
            floor_heights: list[float] | None = None, noise_px: float | None = None,
            sets: Sets | None = None, target_spec: str | None = None) -> PlanState:
    """The state before planning: cameras, covariance, objective rows, candidates and target.
    With ``calib`` the calibration's covariance (``sets`` then only say which presses were made);
    without, the rig's priors plus the information of the presses of ``sets``."""
    goal = targets.parse(target_spec, [c.name for c in rig.cameras])
    made = None
    if calib is not None:
        cams, C, s = prior.from_calib(calib)
        C = prior.release_held(cams, C, rig)
        start = "calibration"
    else:
        cams, C = prior.from_rig(rig)
        s = prior.DEFAULT_NOISE_PX
        start = "rig priors"
    free = np.diag(C) > 0
    C0 = C[np.ix_(free, free)]
    if sets is not None:
        if calib is None:
            C0, used, s = prior.add_sets(rig, cams, C0, free, sets, noise_px)
            start = f"rig priors + {used} presses of the sets"
        made = prior.sets_presses(rig, cams, sets)[0]
    s = noise_px if noise_px is not None else s
    base = rig.board.height_m if rig.board.height_m is not None else 0.45
    fh = floor_heights or list(rig.board.heights_m or [base])
    hs = heights_m or [base]
    board = np.asarray(rig.board.points_m, dtype=float)
    free_h = sorted({round(h, 3) for h in fh} | {0.9})
    cand = info.candidates(cams, board, fh, free_h)
    cand = cand.take(np.asarray(info.seen_by(cams, cand, board).any(axis=1)))   # only what some camera sees
    rows = objective_rows(cams, hs, free)
    if goal.camera is not None and goal.camera not in [c.name for c in cams]:
        raise InvalidInput(f"--target {goal.spec}: the calibration has no camera {goal.camera}")
    return PlanState(cams, free, C0, C0.copy(), hs, rows, cand, s, goal, made, start)


def _gains(fac: info.Factors, C: np.ndarray, Y: np.ndarray, chunk: int) -> np.ndarray:
    """Per candidate ``tr(S dC)``, dC the covariance drop of adding it (Y = C S C), ``chunk`` at a
    time: ``tr((I + u C u^T)^-1 u Y u^T)`` on each candidate's own columns."""
    M, r, _ = fac.U.shape
    out = np.empty(M)
    eye = np.eye(r)[None]
    for a in range(0, M, chunk):
        b = min(M, a + chunk)
        u, cl = fac.U[a:b], fac.cols[a:b]
        ix = (cl[:, :, None], cl[:, None, :])
        ut = np.swapaxes(u, 1, 2)
        K = eye + u @ C[ix] @ ut
        W = u @ Y[ix] @ ut
        out[a:b] = np.trace(np.linalg.solve(K, W), axis1=1, axis2=2)
    return out


def greedy(state: PlanState, board: np.ndarray, n: int, chunk: int = CHUNK
           ) -> list[tuple[int, float, float, list[str]]]:
    """Pick ``n`` presses; returns [(candidate index, localisation target after it mm, the plan's
    target after it, cameras)] and updates ``state.C``."""
    fac = info.factors(state.cams, board, state.cand, state.noise_px, state.free)
    useful = np.asarray(fac.seen.any(axis=1))
    fac, idx = fac.take(useful), np.flatnonzero(useful)
    if not len(idx):
        raise InvalidInput("plan: no candidate press is fully seen by any camera (check the rig's "
                           "pose guesses and board)")
    r = fac.U.shape[1]
    picks = []
    C = state.C
    for _ in range(n):
        S = state.goal.form(state, C)
        gain = _gains(fac, C, C @ S @ C, chunk)
        m = int(np.argmax(gain))
        u, cl = fac.U[m], fac.cols[m]
        CU = C[:, cl] @ u.T
        K = np.eye(r) + u @ C[np.ix_(cl, cl)] @ u.T
        C = C - CU @ np.linalg.solve(K, CU.T)
        C = 0.5 * (C + C.T)
        after, _ = target(state.rows, C)
        picks.append((int(idx[m]), after, state.goal.value(state, C),
                      [state.cams[i].name for i in np.flatnonzero(fac.seen[m])]))
    state.C = C
    return picks


def run(rig: Rig, calib: Result | None = None, *, heights_m: list[float] | None = None, n: int = 20,
        noise_px: float | None = None, sets: Sets | None = None, target_spec: str | None = None
        ) -> tuple[Plan, PlanState]:
    """The plan of the next ``n`` presses (see the module docstring)."""
    if n < 1:
        raise InvalidInput("plan: -n must be >= 1")
    state = prepare(rig, calib, heights_m, noise_px=noise_px, sets=sets, target_spec=target_spec)
    board = np.asarray(rig.board.points_m, dtype=float)
    before, before_h = target(state.rows, state.C0)
    goal_before = state.goal.value(state, state.C0)
    picks = greedy(state, board, n)
    presses = []
    prev = goal_before
    for k, (m, after, goal_after, cams) in enumerate(picks):
        c = state.cand
        presses.append(PlanPress(
            index=k, mount=str(c.mount[m]), x_m=round(float(c.xyz[m, 0]), 4), y_m=round(float(c.xyz[m, 1]), 4),
            yaw_rad=round(float(c.yaw[m]), 4), height_m=round(float(c.xyz[m, 2]), 4),
            tilt_rad=[round(float(t), 4) for t in c.tilt[m]],
            gain=round(float(1.0 - goal_after / prev), 4) if prev > 0 else 0.0,
            after_mm=round(after, 4), target_after=round(goal_after, 4), cameras=cams))
        prev = goal_after
    after, after_h = target(state.rows, state.C)
    g = state.goal
    plan = Plan(schema_version="pixart.plan/1",
                target=PlanTarget(kind=g.kind, camera=g.camera, units=g.units, heights_m=list(state.heights)),
                predicted=PlanPredicted(before_mm=round(before, 4), after_mm=round(after, 4),
                                        target_before=round(goal_before, 4),
                                        target_after=round(g.value(state, state.C), 4)),
                presses=presses,
                extra={"before_per_height_mm": [round(v, 4) for v in before_h],
                       "after_per_height_mm": [round(v, 4) for v in after_h],
                       "after_error_p95_band_mm": targets.error_band(state.rows, state.C),
                       "candidates": int(len(state.cand.T)), "noise_px": state.noise_px,
                       "start": state.start,
                       "presses_made": int(len(state.made.T)) if state.made is not None else 0,
                       "definition": "before_mm/after_mm: p95 over the seen floor of the single-camera "
                       "localisation sigma (calibration part, floor frame), worst of the heights; "
                       "after_error_p95_band_mm: 5/50/95 % of the measured p95 error one calibration "
                       "following the plan would show (errors drawn from the predicted covariance); "
                       f"target_*: {targets.KINDS[g.kind]} (docs/plan.md)"})
    return plan, state


def table_lines(plan: Plan) -> list[str]:
    """The plan as a terminal table (with the target's column when it is not the localisation p95)."""
    t = plan.target
    other = t.kind != "localisation_p95_mm"
    name = f"{'focal ' + (t.camera or '') if t.kind == 'focal_sigma' else 'worst height'} {t.units}"
    lines = ["  #  mount     x m    y m   yaw deg  height m  tilt deg      after mm"
             + (f" {name:>16s}" if other else "") + "  gain  cameras"]
    for p in plan.presses:
        tilt = f"{np.degrees(p.tilt_rad[0]):+.0f},{np.degrees(p.tilt_rad[1]):+.0f}"
        col = f" {p.target_after or 0:16.3f}" if other else ""
        lines.append(f"{p.index:3d}  {p.mount:5s} {p.x_m:7.2f} {p.y_m:6.2f} {np.degrees(p.yaw_rad):8.0f}"
                     f" {p.height_m:9.2f} {tilt:>9s} {p.after_mm or 0:13.3f}{col} {p.gain:5.2f}  "
                     f"{','.join(p.cameras)}")
    return lines
