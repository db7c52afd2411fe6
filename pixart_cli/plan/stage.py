"""``pixart plan``: the next presses that most reduce the localisation sigma (docs/plan.md).

``run(rig, calib=None, *, heights_m=None, n=20) -> (Plan, PlanState)``. The state of knowledge is
the joint covariance ``C`` of every camera's intrinsics and pose: the calibration's
(``result.json`` ``extra.localisation``) or, without one, the rig's priors (pose guesses, intrinsic
sigmas; unknown intrinsics get a wide prior). The target is the p95 over the seen floor of the
single-camera localisation sigma (calibration part, after the x, y, yaw alignment the floor cannot
fix; solver/locsigma.py) at each height, the worst height counting. Greedy: at each step the
candidate press (plan/info.py) with the largest drop of a weighted sum of the grid's variances
(weights = the current variances, so the worst places count most) is taken and ``C`` updated by
Woodbury with its information; the p95 is then recomputed exactly.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from pixart_cli import geometry
from pixart_cli.errors import InvalidInput
from pixart_cli.models.plan import Plan, PlanPredicted, PlanPress, PlanTarget
from pixart_cli.models.result import Result
from pixart_cli.models.rig import Rig
from pixart_cli.plan import info
from pixart_cli.solver import locsigma as ls

log = logging.getLogger(__name__)

DEFAULT_NOISE_PX = 0.15
WIDE = {"f": 100.0, "u": 60.0, "other": 0.3}   # 1-sigma of an intrinsic without a prior (px, px, unitless)
GRID_STEP_M = 0.1


@dataclass
class PlanState:
    """The cameras, the free parameters (mask over the joint layout), the covariance over them
    before (``C0``) and after (``C``) the plan, the objective rows per height, the candidates."""

    cams: list[ls.LocCamera]
    free: np.ndarray
    C0: np.ndarray
    C: np.ndarray
    heights: list[float]
    rows: list[tuple[np.ndarray, np.ndarray]]   # per height: (grid xy (R, 2), A (R, 2, nf))
    cand: info.Candidates
    noise_px: float


def _wide(name: str) -> float:
    return WIDE["f"] if name in ("fu", "fv", "fx", "fy") else (
        WIDE["u"] if name in ("u0", "v0", "cx", "cy") else WIDE["other"])


def _release_held(cams: list[ls.LocCamera], C: np.ndarray, rig: Rig) -> np.ndarray:
    """A parameter the solve held (zero variance) that the rig does not fix gets a wide prior: a
    later solve with more data frees it again (EUCM beta stays held: unobservable at these fields
    of view)."""
    from pixart_cli import cameras as registry

    fixed = {c.name: set(c.fixed or []) for c in rig.cameras}
    C = C.copy()
    k = 0
    for c in cams:
        for p in registry.info(c.model).params:
            if C[k, k] <= 0 and p not in fixed.get(c.name, set()) and not (c.model == "eucm" and p == "beta"):
                C[k, k] = _wide(p) ** 2
            k += 1
        k += 6
    return C


def _from_calib(calib: Result) -> tuple[list[ls.LocCamera], np.ndarray, float]:
    loc = (calib.extra or {}).get("localisation")
    if not isinstance(loc, dict) or "covariance" not in loc:
        raise InvalidInput("calib: the result has no extra.localisation covariance (re-solve it "
                           "with this version of pixart solve)")
    by = {c.name: c for c in calib.cameras}
    cams = []
    for e in loc["cameras"]:
        c = by[e["name"]]
        cams.append(ls.LocCamera(c.name, c.model, np.asarray(c.values, dtype=float),
                                 np.asarray(c.T_ref_cam, dtype=float), c.image_width or 1024,
                                 c.image_height or 768))
    return cams, np.asarray(loc["covariance"], dtype=float), float(loc.get("noise_px") or DEFAULT_NOISE_PX)


def _from_rig(rig: Rig) -> tuple[list[ls.LocCamera], np.ndarray]:
    from pixart_cli import cameras as registry

    cams, var = [], []
    for c in rig.cameras:
        if c.pose_guess is None:
            raise InvalidInput(f"rig: camera {c.name} has no pose_guess; plan needs one per camera "
                               "(or give --calib)")
        params = registry.info(c.model).params
        sig = []
        for j, p in enumerate(params):
            s = c.values_sigma[j] if c.values_sigma is not None else None
            if p in (c.fixed or []) or (c.model == "eucm" and p == "beta"):
                s = 0.0
            if s is None:
                s = _wide(p)
            sig.append(float(s))
        sig += list(c.pose_guess.sigma_m3()) + list(c.pose_guess.sigma_rad3())
        var += [s * s for s in sig]
        cams.append(ls.LocCamera(c.name, c.model, np.asarray(c.values, dtype=float),
                                 geometry.parse_transform(c.pose_guess.value), rig.image.width,
                                 rig.image.height))
    return cams, np.diag(var)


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


def sigmas(rows: list[tuple[np.ndarray, np.ndarray]], C: np.ndarray) -> list[np.ndarray]:
    """Per height the sigma (mm) of each row point."""
    return [1000.0 * np.sqrt(np.clip(np.einsum("rak,kl,ral->r", A, C, A), 0, None)) for _, A in rows]


def target(rows: list[tuple[np.ndarray, np.ndarray]], C: np.ndarray) -> tuple[float, list[float]]:
    """(worst p95 over the heights, p95 per height), mm."""
    p = [float(np.percentile(s, 95)) if len(s) else float("nan") for s in sigmas(rows, C)]
    return max(p), p


def prepare(rig: Rig, calib: Result | None, heights_m: list[float] | None = None,
            floor_heights: list[float] | None = None, noise_px: float | None = None) -> PlanState:
    """The state before planning: cameras, covariance, objective rows and candidates."""
    if calib is not None:
        cams, C, s = _from_calib(calib)
        C = _release_held(cams, C, rig)
    else:
        cams, C = _from_rig(rig)
        s = DEFAULT_NOISE_PX
    s = noise_px if noise_px is not None else s
    base = rig.board.height_m if rig.board.height_m is not None else 0.45
    fh = floor_heights or list(rig.board.heights_m or [base])
    hs = heights_m or [base]
    free = np.diag(C) > 0
    board = np.asarray(rig.board.points_m, dtype=float)
    free_h = sorted({round(h, 3) for h in fh} | {0.9})
    cand = info.candidates(cams, board, fh, free_h)
    rows = objective_rows(cams, hs, free)
    C0 = C[np.ix_(free, free)]
    return PlanState(cams, free, C0, C0.copy(), hs, rows, cand, s)


def greedy(state: PlanState, board: np.ndarray, n: int) -> list[tuple[int, float, list[str]]]:
    """Pick ``n`` presses; returns [(candidate index, target after it mm, cameras)] and updates
    ``state.C``."""
    U, seen = info.factors(state.cams, board, state.cand, state.noise_px, state.free)
    useful = seen.any(axis=1)
    U, seen, idx = U[useful], seen[useful], np.flatnonzero(useful)
    if not len(idx):
        raise InvalidInput("plan: no candidate press is fully seen by any camera (check the rig's "
                           "pose guesses and board)")
    A_all = np.concatenate([A for _, A in state.rows])
    r = U.shape[1]
    eye = np.eye(r)[None]
    picks = []
    C = state.C
    for _ in range(n):
        s2 = np.einsum("rak,kl,ral->r", A_all, C, A_all)
        w = s2 / max(float(s2.mean()), 1e-300)
        S = np.einsum("r,rak,ral->kl", w, A_all, A_all)
        UC = U @ C                                   # (M, r, nf)
        K = eye + UC @ np.swapaxes(U, 1, 2)          # (M, r, r)
        W = UC @ S @ np.swapaxes(UC, 1, 2)           # U C S C U^T
        gain = np.trace(np.linalg.solve(K, W), axis1=1, axis2=2)
        m = int(np.argmax(gain))
        C = C - UC[m].T @ np.linalg.solve(K[m], UC[m])
        C = 0.5 * (C + C.T)
        after, _ = target(state.rows, C)
        picks.append((int(idx[m]), after, [state.cams[i].name for i in np.flatnonzero(seen[m])]))
    state.C = C
    return picks


def run(rig: Rig, calib: Result | None = None, *, heights_m: list[float] | None = None, n: int = 20,
        noise_px: float | None = None) -> tuple[Plan, PlanState]:
    """The plan of the next ``n`` presses (see the module docstring)."""
    if n < 1:
        raise InvalidInput("plan: -n must be >= 1")
    state = prepare(rig, calib, heights_m, noise_px=noise_px)
    board = np.asarray(rig.board.points_m, dtype=float)
    before, before_h = target(state.rows, state.C0)
    picks = greedy(state, board, n)
    presses = []
    prev = before
    for k, (m, after, cams) in enumerate(picks):
        c = state.cand
        presses.append(PlanPress(
            index=k, mount=str(c.mount[m]), x_m=round(float(c.xyz[m, 0]), 4), y_m=round(float(c.xyz[m, 1]), 4),
            yaw_rad=round(float(c.yaw[m]), 4), height_m=round(float(c.xyz[m, 2]), 4),
            tilt_rad=[round(float(t), 4) for t in c.tilt[m]],
            gain=round(float(1.0 - after / prev), 4) if prev > 0 else 0.0,
            after_mm=round(after, 4), cameras=cams))
        prev = after
    after, after_h = target(state.rows, state.C)
    plan = Plan(schema_version="pixart.plan/1",
                target=PlanTarget(kind="localisation_p95_mm", heights_m=list(state.heights)),
                predicted=PlanPredicted(before_mm=round(before, 4), after_mm=round(after, 4)),
                presses=presses,
                extra={"before_per_height_mm": [round(v, 4) for v in before_h],
                       "after_per_height_mm": [round(v, 4) for v in after_h],
                       "candidates": int(len(state.cand.T)), "noise_px": state.noise_px,
                       "start": "calibration" if calib is not None else "rig priors",
                       "definition": "p95 over the seen floor of the single-camera localisation sigma "
                       "(calibration part, floor frame), worst of the heights (docs/plan.md)"})
    return plan, state


def table_lines(plan: Plan) -> list[str]:
    """The plan as a terminal table."""
    lines = ["  #  mount     x m    y m   yaw deg  height m  tilt deg      after mm  gain  cameras"]
    for p in plan.presses:
        tilt = f"{np.degrees(p.tilt_rad[0]):+.0f},{np.degrees(p.tilt_rad[1]):+.0f}"
        lines.append(f"{p.index:3d}  {p.mount:5s} {p.x_m:7.2f} {p.y_m:6.2f} {np.degrees(p.yaw_rad):8.0f}"
                     f" {p.height_m:9.2f} {tilt:>9s} {p.after_mm or 0:13.3f} {p.gain:5.2f}  "
                     f"{','.join(p.cameras)}")
    return lines
