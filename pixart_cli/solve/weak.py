"""Entangled intrinsics: hold one parameter of each direction the data cannot resolve (docs/job_solve.md).

After a first (probe) solve, every weak direction of the solver's observability analysis whose
significant components (``|coefficient| >= SIGNIFICANT`` in normalised parameter space) are all
intrinsics of ONE camera and whose level is ``unobservable`` or ``entangled`` gets one parameter held
at its start value: the first free entry of the model's preference list (``HOLD_PREFERENCE``) that
takes part in the direction. The problem is then re-solved; the result reports each removed
direction (``extra.determined``) and a plain-language warning. A direction with no preferred
parameter in it (e.g. focal length against camera height, or a pinhole's focal lengths) is left to
the generic ``weak_direction`` warning: holding a focal length or a principal point would make the
model wrong where data exist.

EUCM alpha/beta keeps its own codes (``alpha_beta_unobservable``, ``beta_unobservable``; beta is
eucm's preferred parameter) and is handled first by :func:`pixart_cli.solve.diagnose.alpha_beta`;
this module covers every model with the same rule.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pixart_cli.models.result import Warning_
from pixart_cli.solver import Problem, Solution

log = logging.getLogger(__name__)

SIGNIFICANT = 0.2   # a component at least this large (unit vector, normalised space) takes part
LEVELS = ("unobservable", "entangled")
MAX_ROUNDS = 3      # plan / hold / probe rounds: holding one term can leave the next one entangled
CHI2_PER_HOLD = 9.0  # a camera's whitened chi-square may grow by this (3 sigma) per held term
EUCM_CHI2_PER_HOLD = 1.0  # EUCM beta, decided by the chi-square alone: held within its own sigma
EUCM_UNDETERMINED_SIGMA = 1.0  # ... when the data determine beta; a free beta whose sigma exceeds a
# whole unit (its range is 0.1-10) is a point on the alpha-beta valley, not a measurement: it is held
# unless holding it costs CHI2_PER_HOLD (3 sigma) like any other hold. On the lab (45 deg field)
# the free beta's sigma is 9-20 and holding it raised the chi-square by 0.8-1.5: released at the
# strict limit, its halves landed at beta 10 and 0.5 and cross-validation's linearised projection
# prediction (sigma 16 along a curved valley) came out 20x the measured disagreement.
MAX_BIAS = 1.0       # the held solve's projections within this many of its sigmas of the free one's
MAX_VAR_RATIO = 1.5  # free / held projection variance (median over the observed pixels)

#: Per model, the parameters that may be held when they take part in an entangled direction, most
#: preferred first: the highest-order (least measured, least harmful at narrow fields of view)
#: terms. Focal lengths and principal points are never held.
HOLD_PREFERENCE: dict[str, tuple[str, ...]] = {
    "eucm": ("beta",),
    "ucm": ("xi",),
    "mei": ("k3", "xi", "k2", "k4", "k5"),
    "kb": ("k4", "k3", "k2"),
    "radtan": ("k3", "p1", "p2", "k2"),
    "ds": ("alpha", "xi"),
    "pinhole": (),
}


@dataclass
class Hold:
    """One parameter held because of one weak direction: ``camera`` index into problem.cameras,
    ``param`` the held parameter's name (registry order ``index``), ``value`` the start value it is
    held at, ``free_value`` / ``free_sigma`` its value and sigma in the probe (sigma None when
    undetermined), ``direction`` the (parameter, coefficient) components of the direction (unit,
    normalised space), ``slopes`` per other component the change per unit of the held parameter
    along the valley (probe covariance ``C_ih / C_hh``; None when not finite)."""

    camera: int
    camera_name: str
    model: str
    param: str
    index: int
    value: float
    free_value: float
    free_sigma: float | None
    level: str
    ratio: float
    direction: list[tuple[str, float]]
    slopes: dict[str, float | None] = field(default_factory=dict)
    free_values: np.ndarray = field(default_factory=lambda: np.zeros(0))   # its values in the free solve
    kept: bool = True       # False: released, the data see the direction in the projections
    bias: float | None = None    # projection_check figures of the held solve
    var_ratio: float | None = None
    chi2_rise: float | None = None   # the camera's chi-square rise by the hold, in units of the noise
    chi2_limit: float | None = None  # CHI2_PER_HOLD per held term of the camera
    decided_by: str | None = None    # the test that released the hold ("chi2", "projection_bias",
                                     # "variance_ratio") or "none" (all passed: held)
    source: str = "weak_direction"   # or "eucm_alpha_beta" (diagnose.alpha_beta's candidate)


def _camera_of(name: str, problem: Problem) -> tuple[int, str] | None:
    """(camera index, parameter) of an intrinsic's name ``cam.param``; None for poses and others."""
    if name.startswith("pose:"):
        return None
    for k, cam in enumerate(problem.cameras):
        if name.startswith(cam.name + "."):
            return k, name[len(cam.name) + 1:]
    return None


def plan(problem: Problem, sol: Solution, start: list[np.ndarray],
         skip: set[int] | None = None) -> list[Hold]:
    """The parameters to hold after the probe ``sol`` (``start``: each camera's start values;
    ``skip``: camera indices already handled, e.g. EUCM beta fixed). One parameter per direction,
    never the same one twice."""
    from pixart_cli import cameras as registry

    idx = {n: i for i, n in enumerate(sol.param_names)}
    cov = np.asarray(sol.covariance, dtype=float)
    taken: set[tuple[int, str]] = set()
    out: list[Hold] = []
    for w in sol.weak_directions:
        if w.level not in LEVELS:
            continue
        comps = [(n, c) for n, c in w.components if abs(c) >= SIGNIFICANT]
        owners = [_camera_of(n, problem) for n, _ in comps]
        if not comps or any(o is None for o in owners):
            continue
        cams = {o[0] for o in owners if o is not None}
        if len(cams) != 1:
            continue
        k = cams.pop()
        if skip and k in skip:
            continue
        cam = problem.cameras[k]
        params = list(registry.info(cam.model).params)
        fixed = np.asarray(cam.fixed, dtype=bool)
        present = {o[1] for o in owners if o is not None}
        choice = next((p for p in HOLD_PREFERENCE.get(cam.model, ())
                       if p in present and (k, p) not in taken and not fixed[params.index(p)]), None)
        if choice is None:
            continue
        taken.add((k, choice))
        j = params.index(choice)
        key = f"{cam.name}.{choice}"
        h_i = idx.get(key)
        free_sigma = None
        slopes: dict[str, float | None] = {}
        if h_i is not None and cov.size:
            chh = cov[h_i, h_i]
            if np.isfinite(chh) and chh > 0:
                free_sigma = float(np.sqrt(chh))
            for n, _ in w.components:
                if n == key or n not in idx:
                    continue
                cih = cov[idx[n], h_i]
                slopes[n] = float(cih / chh) if free_sigma and np.isfinite(cih) else None
        out.append(Hold(camera=k, camera_name=cam.name, model=cam.model, param=choice, index=j,
                        value=float(start[k][j]), free_value=float(cam.values[j]), free_sigma=free_sigma,
                        level=w.level, ratio=float(w.ratio),
                        direction=[(n, float(c)) for n, c in w.components], slopes=slopes,
                        free_values=np.asarray(cam.values, dtype=float).copy()))
        log.info("camera %s: %s held at %.6g (%s direction, ratio %.2g: %s)", cam.name, choice,
                 start[k][j], w.level, w.ratio, ", ".join(f"{n} {c:+.2f}" for n, c in comps))
    return out


def eucm_beta_holds(sol: Solution, cams: list[int], beta0: list[float | None]) -> list[Hold]:
    """Holds of EUCM beta at its start value for the cameras ``cams`` where the probe ``sol`` finds
    alpha and beta entangled (:func:`pixart_cli.solve.diagnose.alpha_beta`), to be tested by
    :func:`costly` like every other hold; ``value`` the start beta."""
    idx = {n: i for i, n in enumerate(sol.param_names)}
    cov = np.asarray(sol.covariance, dtype=float)
    out = []
    for k in cams:
        cam = sol.problem.cameras[k]
        b0 = beta0[k]
        if b0 is None:
            continue
        key = f"{cam.name}.beta"
        s = None
        if key in idx and cov.size and np.isfinite(cov[idx[key], idx[key]]) and cov[idx[key], idx[key]] > 0:
            s = float(np.sqrt(cov[idx[key], idx[key]]))
        slope = None
        akey = f"{cam.name}.alpha"
        if s and akey in idx and np.isfinite(cov[idx[akey], idx[key]]):
            slope = float(cov[idx[akey], idx[key]] / s ** 2)
        out.append(Hold(camera=k, camera_name=cam.name, model="eucm", param="beta", index=1,
                        value=float(b0), free_value=float(cam.values[1]), free_sigma=s, level="entangled",
                        ratio=float("nan"), direction=[(akey, 1.0), (key, 1.0)],
                        slopes={akey: slope}, free_values=np.asarray(cam.values, dtype=float).copy(),
                        source="eucm_alpha_beta"))
    return out


def apply_eucm(problem: Problem, holds: list[Hold]) -> None:
    """Hold beta at its start value, alpha rescaled to keep alpha*beta (in place)."""
    for h in holds:
        cam = problem.cameras[h.camera]
        cam.fixed = np.asarray(cam.fixed, dtype=bool).copy()
        cam.values = np.asarray(cam.values, dtype=float).copy()
        cam.fixed[1] = True
        cam.values[0] = float(np.clip(cam.values[0] * cam.values[1] / h.value, 0.0, 1.0))
        cam.values[1] = h.value


def tests(holds: list[Hold]) -> list[dict[str, Any]]:
    """``extra.hold_tests``: every hold tried, whether it was kept and the test that decided."""
    return [{"camera": h.camera_name, "model": h.model, "param": h.param, "source": h.source,
             "kept": h.kept, "decided_by": h.decided_by, "chi2_rise": h.chi2_rise,
             "chi2_limit": h.chi2_limit, "projection_bias_sigma": h.bias,
             "projection_variance_ratio": h.var_ratio, "held_value": h.value,
             "free_value": h.free_value, "free_sigma": h.free_sigma} for h in holds]


def apply(problem: Problem, holds: list[Hold]) -> None:
    """Hold each planned parameter at its start value (in place)."""
    for h in holds:
        cam = problem.cameras[h.camera]
        cam.fixed = np.asarray(cam.fixed, dtype=bool).copy()
        cam.values = np.asarray(cam.values, dtype=float).copy()
        cam.fixed[h.index] = True
        cam.values[h.index] = h.value


def camera_chi2(sol: Solution, free: Solution | None = None, held: Solution | None = None
                ) -> dict[int, float]:
    """Per problem camera, the sum of squared whitened residuals of its valid inlier points. With
    ``free`` and ``held`` (the two solves of a hold test): only the points valid in both and inliers
    of the free one, so both sums count the same points and a hold that turns good points into
    outliers does not hide its cost."""
    out: dict[int, float] = {}
    for bi, blk in enumerate(sol.problem.blocks):
        r = np.asarray(sol.residuals[bi], dtype=float) / np.asarray(blk.sigma, dtype=float)[:, None]
        if free is not None and held is not None:
            m = (np.asarray(free.valid[bi], dtype=bool) & np.asarray(held.valid[bi], dtype=bool)
                 & ~np.asarray(free.outlier[bi], dtype=bool))
        else:
            m = np.asarray(sol.valid[bi], dtype=bool) & ~np.asarray(sol.outlier[bi], dtype=bool)
        out[blk.camera] = out.get(blk.camera, 0.0) + float(np.sum(r[m] ** 2))
    return out


def noise_scale(sol: Solution) -> float:
    """The variance factor that turns a whitened chi-square into units of the data's own noise: the
    free solve's ``sigma2`` (stated point errors of 1 px with 0.05 px residuals give 0.0025, so a
    chi-square rise is judged against the noise the residuals show, not against the stated one)."""
    s2 = float(sol.sigma2)
    return s2 if np.isfinite(s2) and s2 > 0 else 1.0


def costly(before: Solution, after: Solution, holds: list[Hold]) -> set[int]:
    """Cameras whose held terms the data do see, so holding them would make the model wrong (or
    its sigmas too small) where data exist: the camera's chi-square (same points in both solves)
    rose by more than CHI2_PER_HOLD per held term in units of the free solve's own noise
    (:func:`noise_scale`), or over the
    pixels it observed the held solve's projections moved by more than MAX_BIAS of their sigmas
    from the free solve's, or the free projections' variance exceeds MAX_VAR_RATIO times the held
    ones' (the direction is not flat in the image); for EUCM beta the chi-square alone decides,
    with EUCM_CHI2_PER_HOLD (the held beta within one sigma, its own noise, of the free one: a
    beta measured at 2.4 sigma from its start on fisheye data raised the chi-square by 5.6, the cost
    by 1.5 %, and biased alpha by 15 of its held sigmas), the projection figures kept for the report. Sets ``bias`` / ``var_ratio`` /
    ``chi2_rise`` / ``chi2_limit`` and ``decided_by`` (the first failed test, "none") of the holds."""
    c0, c1 = camera_chi2(before, before, after), camera_chi2(after, before, after)
    s2 = noise_scale(before)
    by: dict[int, list[Hold]] = {}
    for h in holds:
        by.setdefault(h.camera, []).append(h)
    out = set()
    for k, hs in by.items():
        rise = (c1.get(k, 0.0) - c0.get(k, 0.0)) / s2
        bias, ratio = projection_check(before, after, k, hs[0].free_values)
        eucm = all(h.source == "eucm_alpha_beta" for h in hs)
        determined = all(h.free_sigma is not None and h.free_sigma < EUCM_UNDETERMINED_SIGMA for h in hs)
        limit = (EUCM_CHI2_PER_HOLD if eucm and determined else CHI2_PER_HOLD) * len(hs)
        tests = (("chi2", rise > limit),
                 ("projection_bias", bool(np.isfinite(bias) and bias > MAX_BIAS)),
                 ("variance_ratio", bool(np.isfinite(ratio) and ratio > MAX_VAR_RATIO)))
        # EUCM beta (only alpha*beta looks determined): the cost decides. Its free solve often sits
        # far along the alpha-beta valley (beta sigma 10-30 on the lab), where the projection
        # figures compare two equally good fits; they are reported, not used.
        deciding = tests[:1] if eucm else tests
        failed = [name for name, bad in deciding if bad]
        for h in hs:
            h.bias, h.var_ratio = _finite(bias), _finite(ratio)
            h.chi2_rise, h.chi2_limit = _finite(rise), limit
            h.decided_by = failed[0] if failed else "none"
        seen = bool(failed)
        log.info("camera %s: holding %s: chi-square %+.1f, projection bias %.2f sigma, variance "
                 "ratio %.2f%s", before.problem.cameras[k].name, ", ".join(h.param for h in hs),
                 rise, bias, ratio, ": released" if seen else "")
        if seen:
            out.add(k)
    return out


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _intrinsics_cov(sol: Solution, k: int) -> tuple[list[int], np.ndarray]:
    """(free registry indices, their covariance block) of problem camera ``k`` in ``sol``."""
    from pixart_cli import cameras as registry

    cam = sol.problem.cameras[k]
    idx = {n: i for i, n in enumerate(sol.param_names)}
    params = registry.info(cam.model).params
    free = [j for j, p in enumerate(params) if f"{cam.name}.{p}" in idx]
    rows = [idx[f"{cam.name}.{params[j]}"] for j in free]
    cov = np.asarray(sol.covariance, dtype=float)
    C = cov[np.ix_(rows, rows)] if cov.size and rows else np.zeros((len(rows), len(rows)))
    return free, C


def projection_check(before: Solution, after: Solution, k: int, free_values: np.ndarray
                     ) -> tuple[float, float]:
    """How the holds of camera ``k`` show in its projections over the pixels it observed (a 9x7
    grid on their bounding box; camera-frame rays unprojected with the free solution ``before``,
    values ``free_values``: for a central model the pixel of a ray does not depend on its depth): (largest |uv_held - uv_free| in units of
    the held solution's projection sigma per axis, median ratio of the free to the held projection
    variance; nan when a covariance is not finite). A held direction invisible in the projections
    gives a small bias and a ratio near 1."""
    from pixart_cli import cameras as registry

    cam = after.problem.cameras[k]
    m = registry.get(cam.model)
    uv_obs = np.concatenate([b.uv for b in after.problem.blocks if b.camera == k] or [np.zeros((0, 2))])
    if not len(uv_obs):
        return 0.0, 1.0
    lo, hi = uv_obs.min(axis=0), uv_obs.max(axis=0)
    gu, gv = np.meshgrid(np.linspace(lo[0], hi[0], 9), np.linspace(lo[1], hi[1], 7))
    rays, ok = m.unproject(free_values, np.c_[gu.ravel(), gv.ravel()])
    if not ok.any():
        return 0.0, 1.0
    X = rays[ok]
    uv_free, _, _, Jf = m.project_jacobian(free_values, X)
    uv_held, _, _, Jh = m.project_jacobian(cam.values, X)
    fb, Cb = _intrinsics_cov(before, k)
    fa, Ca = _intrinsics_cov(after, k)
    var_h = np.einsum("nip,pq,niq->ni", Jh[:, :, fa], Ca, Jh[:, :, fa])
    var_f = np.einsum("nip,pq,niq->ni", Jf[:, :, fb], Cb, Jf[:, :, fb])
    with np.errstate(invalid="ignore", divide="ignore"):
        bias = np.abs(uv_held - uv_free) / np.sqrt(np.maximum(var_h, 1e-18))
        ratio = var_f / np.maximum(var_h, 1e-18)
    b = float(np.max(bias)) if np.all(np.isfinite(bias)) else float("nan")
    r = float(np.median(ratio)) if np.all(np.isfinite(ratio)) else float("nan")
    return b, r


def release(problem: Problem, holds: list[Hold]) -> None:
    """Free the held parameters again, back at their probe values (in place); ``kept`` False."""
    for h in holds:
        h.kept = False
        cam = problem.cameras[h.camera]
        cam.fixed[h.index] = False
        if h.source == "eucm_alpha_beta":   # alpha was rescaled with the hold: both back
            cam.values = np.asarray(h.free_values, dtype=float).copy()
        else:
            cam.values[h.index] = h.free_value


def report(holds: list[Hold], sol: Solution, job_name: dict[int, str] | None = None
           ) -> tuple[list[Warning_], list[dict[str, Any]]]:
    """Warnings and ``extra.determined`` entries for the holds, with the final solution ``sol``
    (the other components' values and sigmas hold for the held value). ``job_name``: problem camera
    index -> name to print (defaults to the problem's)."""
    from pixart_cli import cameras as registry

    idx = {n: i for i, n in enumerate(sol.param_names)}
    cov = np.asarray(sol.covariance, dtype=float)
    warnings: list[Warning_] = []
    determined: list[dict[str, Any]] = []
    by_cam: dict[int, list[Hold]] = {}
    for h in holds:
        by_cam.setdefault(h.camera, []).append(h)
    for k, hs_all in by_cam.items():
        cam = sol.problem.cameras[k]
        name = (job_name or {}).get(k, cam.name)
        pre = cam.name + "."
        params = list(registry.info(cam.model).params)
        for h in hs_all:
            if not h.kept or h.source == "eucm_alpha_beta":   # kept beta: the alpha*beta entry
                continue
            others = []
            for n, _ in h.direction:
                if n == pre + h.param or not n.startswith(pre):
                    continue
                s = None
                if n in idx and cov.size and np.isfinite(cov[idx[n], idx[n]]) and cov[idx[n], idx[n]] >= 0:
                    s = float(np.sqrt(cov[idx[n], idx[n]]))
                j = params.index(n[len(pre):])
                others.append({"name": n[len(pre):], "value": float(cam.values[j]), "sigma": s,
                               "slope": h.slopes.get(n)})
            determined.append({
                "camera": name, "model": h.model, "level": h.level, "ratio": h.ratio,
                "held": h.param, "held_value": h.value, "free_value": h.free_value,
                "free_sigma": h.free_sigma, "combination": None,
                "direction": [{"name": n[len(pre):] if n.startswith(pre) else n, "coefficient": c}
                              for n, c in h.direction],
                "given_held": others, "projection_bias_sigma": h.bias,
                "projection_variance_ratio": h.var_ratio})
        for kept, hs in ((True, [h for h in hs_all if h.kept and h.source != "eucm_alpha_beta"]),
                         (False, [h for h in hs_all if not h.kept])):
            if not hs:
                continue
            terms = ", ".join(sorted({n[len(pre):] for h in hs for n, c in h.direction
                                      if abs(c) >= SIGNIFICANT and n.startswith(pre)}))
            if kept:
                held = ", ".join(f"{h.param} = {h.value:.4g}" for h in hs)
                warnings.append(Warning_(
                    code="intrinsics_entangled",
                    message=(f"{name}: the data determine only a combination of {terms} (their effects "
                             f"are nearly identical over the image area observed); held {held} and "
                             "re-solved the others, whose sigmas hold for that value"),
                    advice=("projections where the board was seen are still right; to measure the held "
                            "term add board views near the image edges and corners (a wider field), or "
                            "give a bench calibration as values_sigma"),
                    cameras=[name]))
            else:
                sig = ", ".join(f"{h.param} sigma {h.free_sigma:.3g}" for h in hs if h.free_sigma)
                warnings.append(Warning_(
                    code="intrinsics_correlated",
                    message=(f"{name}: {terms} nearly trade off (only a combination is well determined"
                             f"{'; ' + sig if sig else ''}), but holding one would move the projections "
                             "where data exist, so all were left free: use the projections and the "
                             "full covariance, not these parameters one by one"),
                    advice=("board views near the image edges and corners separate them, or give a "
                            "bench calibration as values_sigma"),
                    cameras=[name]))
    return warnings, determined


def explained(holds: list[Hold]) -> set[str]:
    """Parameter names covered by a hold's warning (not repeated as ``weak_direction``)."""
    out: set[str] = set()
    for h in holds:
        out.update(n for n, c in h.direction if abs(c) >= SIGNIFICANT)
    return out
