"""What a plan minimises: one registry of targets (``pixart plan --target``, plan.json
``target.kind``; docs/plan.md).

A target is a figure of the covariance ``C`` over the free parameters (``value``) and the quadratic
form ``S`` whose drop ``tr(S dC)`` the greedy step maximises (``form``; weights taken at the current
``C`` so the worst places, or the worst camera, count most).

- ``localisation_p95_mm`` (default): p95 over the seen floor of the single-camera localisation
  sigma at each height, the worst height counting, mm;
- ``focal_sigma:<camera>``: that camera's focal-length sigma, RMS of its two focal parameters, px;
- ``worst_camera_height``: the largest sigma of a camera's height (z of its pose), mm.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from pixart_cli import cameras as registry
from pixart_cli.errors import InvalidInput
from pixart_cli.solver import locsigma as ls

FOCAL = ("fu", "fv", "fx", "fy")


class PlanState(Protocol):
    """What a target reads of the plan's state (plan/stage.py ``PlanState``)."""

    cams: list[ls.LocCamera]
    free: np.ndarray
    rows: list[tuple[np.ndarray, np.ndarray]]

    @property
    def A2(self) -> np.ndarray: ...


def sigmas(rows: list[tuple[np.ndarray, np.ndarray]], C: np.ndarray) -> list[np.ndarray]:
    """Per height the sigma (mm) of each row point."""
    return [1000.0 * np.sqrt(np.clip(variances(A, C), 0, None)) for _, A in rows]


def variances(A: np.ndarray, C: np.ndarray) -> np.ndarray:
    """trace(A_r C A_r^T) per row (R,) of A (R, 2, nf), by matrix products."""
    A2 = A.reshape(-1, A.shape[-1])
    return np.sum((A2 @ C) * A2, axis=1).reshape(len(A), -1).sum(axis=1)


def target(rows: list[tuple[np.ndarray, np.ndarray]], C: np.ndarray) -> tuple[float, list[float]]:
    """(worst p95 over the heights, p95 per height), mm."""
    p = [float(np.percentile(s, 95)) if len(s) else float("nan") for s in sigmas(rows, C)]
    return max(p), p




def error_band(rows: list[tuple[np.ndarray, np.ndarray]], C: np.ndarray, draws: int = 200,
               seed: int = 0) -> list[float]:
    """5 / 50 / 95 % points (mm) of what one calibration's measured p95 would be: errors drawn from
    ``C`` (one draw is one calibration, its errors correlated over the whole floor), the p95 of
    their size over each height's rows, the worst height per draw."""
    w, V = np.linalg.eigh(0.5 * (C + C.T))
    L = V * np.sqrt(np.clip(w, 0, None))
    Z = L @ np.random.default_rng(seed).standard_normal((len(C), draws))
    worst = np.zeros(draws)
    for _, A in rows:
        if not len(A):
            continue
        E = (A.reshape(-1, A.shape[-1]) @ Z).reshape(len(A), 2, draws)
        worst = np.maximum(worst, np.percentile(1000.0 * np.linalg.norm(E, axis=1), 95, axis=0))
    return [round(float(v), 4) for v in np.percentile(worst, [5, 50, 95])]


@dataclass
class Target:
    """A target: ``kind`` (plan.json), ``camera`` (focal_sigma), ``units``, and its figure and
    greedy form over a state's free parameters."""

    kind: str
    units: str
    value: Callable[[PlanState, np.ndarray], float]
    form: Callable[[PlanState, np.ndarray], np.ndarray]
    camera: str | None = None

    @property
    def spec(self) -> str:
        return f"{self.kind}:{self.camera}" if self.camera else self.kind


def _loc_value(st: PlanState, C: np.ndarray) -> float:
    return target(st.rows, C)[0]


def _loc_form(st: PlanState, C: np.ndarray) -> np.ndarray:
    A2 = st.A2
    s2 = np.sum((A2 @ C) * A2, axis=1).reshape(-1, 2).sum(axis=1)
    w = s2 / max(float(s2.mean()), 1e-300)
    Aw = A2 * np.sqrt(np.repeat(w, 2))[:, None]
    return Aw.T @ Aw


def free_index(st: PlanState, cam: int, k: int) -> int | None:
    """Index in the free layout of parameter ``k`` (intrinsics, then tx..rz) of camera ``cam``,
    None when it is not free."""
    off = int(sum(c.n for c in st.cams[:cam])) + k
    return int(np.cumsum(st.free)[off] - 1) if st.free[off] else None


def _focal_idx(st: PlanState, name: str) -> list[int]:
    i = [c.name for c in st.cams].index(name)
    params = registry.info(st.cams[i].model).params
    out = [free_index(st, i, k) for k, p in enumerate(params) if p in FOCAL]
    return [j for j in out if j is not None]


def _focal(name: str) -> Target:
    def value(st: PlanState, C: np.ndarray) -> float:
        idx = _focal_idx(st, name)
        return float(np.sqrt(np.mean(np.diag(C)[idx]))) if idx else 0.0

    def form(st: PlanState, C: np.ndarray) -> np.ndarray:
        S = np.zeros_like(C)
        for j in _focal_idx(st, name):
            S[j, j] = 1.0
        return S

    return Target("focal_sigma", "px", value, form, camera=name)


def _height_idx(st: PlanState) -> list[int]:
    out = [free_index(st, i, len(c.values) + 2) for i, c in enumerate(st.cams)]
    return [j for j in out if j is not None]


def _height_value(st: PlanState, C: np.ndarray) -> float:
    idx = _height_idx(st)
    return 1000.0 * float(np.sqrt(np.max(np.diag(C)[idx]))) if idx else 0.0


def _height_form(st: PlanState, C: np.ndarray) -> np.ndarray:
    idx = _height_idx(st)
    S = np.zeros_like(C)
    if idx:
        v = np.diag(C)[idx]
        S[idx, idx] = (v / max(float(v.max()), 1e-300)) ** 4   # the worst camera counts most
    return S


KINDS = {
    "localisation_p95_mm": "p95 over the seen floor of the single-camera localisation sigma at the "
                           "heights, worst height, mm",
    "focal_sigma": "focal_sigma:<camera>: that camera's focal-length sigma (RMS of its two focal "
                   "parameters), px",
    "worst_camera_height": "the largest sigma of a camera's height (z of its pose), mm",
}


def parse(spec: str | None, camera_names: list[str]) -> Target:
    """The target named by ``--target`` (None: the default)."""
    kind, _, arg = (spec or "localisation_p95_mm").partition(":")
    if kind == "localisation_p95_mm" and not arg:
        return Target(kind, "mm", _loc_value, _loc_form)
    if kind == "worst_camera_height" and not arg:
        return Target(kind, "mm", _height_value, _height_form)
    if kind == "focal_sigma":
        if arg not in camera_names:
            raise InvalidInput(f"--target {spec}: expected focal_sigma:<camera>, a camera of the rig "
                               f"({', '.join(camera_names)})")
        return _focal(arg)
    raise InvalidInput(f"--target {spec}: unknown target (one of localisation_p95_mm, "
                       "focal_sigma:<camera>, worst_camera_height)")
