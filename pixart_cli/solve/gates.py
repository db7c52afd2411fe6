"""The quality gates of a solution that look for the mistakes users make (docs/job_solve.md, "Gates"):
outlier fraction, solved camera pose against its pose guess, residuals against the measured noise,
cross-validation disagreement against its prediction, and the reference frame asked for.

Each gate is a :class:`Gate` with a value and a threshold. Defaults (``DEFAULTS``) come from
simulated nights of the bundled rigs (docs/job_solve.md says how); every one can be changed with
the solve stage's ``gates`` keyword (``None`` switches a gate off).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pixart_cli import geometry
from pixart_cli.models.job import IrDataBlock
from pixart_cli.models.result import Gate, ResultCamera
from pixart_cli.solve.build import Mapping
from pixart_cli.solve.jobio import ParsedJob
from pixart_cli.solver import Solution

DEFAULTS: dict[str, float] = {
    "max_outlier_fraction": 0.05,         # overall, and per camera (see MIN_POINTS_FOR_FRACTION)
    "max_prior_sigma": 5.0,               # solved camera pose vs its pose guess, in guess sigmas
    "max_noise_ratio": 1.5,               # RMS whitened residual / 1 (sqrt of the variance factor)
    "max_crossval_ratio": 3.0,            # cross-validation measured / predicted disagreement
    "max_frame_sigma": 5.0,               # rigid offset of the solved rig from its pose guesses
    "max_prior_rotation_rad": 2 * math.pi,  # a pose guess's rotation vector norm: above is degrees
    "max_principal_point_off_px": 0.0,    # how far the principal point may lie outside the image
}
NAMES = tuple(DEFAULTS)
# a camera's own outlier fraction is gated once the allowed count is at least 2 points, so that one
# stray point of a camera seen 20 times does not reject a night: per camera the limit is
# max(fraction, 2 / points)
MIN_OUTLIERS_PER_CAMERA = 2


def _thr(gates: dict[str, Any], name: str) -> float | None:
    if name in gates:
        v = gates[name]
        return None if v is None else float(v)
    return DEFAULTS[name]


def outlier_gates(cams: list[ResultCamera], gates: dict[str, Any]) -> list[Gate]:
    lim = _thr(gates, "max_outlier_fraction")
    if lim is None:
        return []
    out: list[Gate] = []
    tot_in = sum(c.n_points for c in cams)
    tot_out = sum(c.n_outliers for c in cams)
    n = tot_in + tot_out
    if n:
        f = tot_out / n
        out.append(Gate(name="max_outlier_fraction", value=f, threshold=lim, passed=f <= lim,
                        detail=f"{tot_out} of {n} points rejected as outliers" + (
                            "" if f <= lim else ": the model does not fit the data (wrong pose "
                            "guesses, --floor with tilted presses, or a wrong camera model)")))
    for c in cams:
        m = c.n_points + c.n_outliers
        if not m:
            continue
        f = c.n_outliers / m
        lim_c = max(lim, MIN_OUTLIERS_PER_CAMERA / m)
        out.append(Gate(name="max_outlier_fraction", value=f, threshold=lim_c, passed=f <= lim_c,
                        camera=c.name, detail=f"{c.n_outliers} of {m} points of {c.name} rejected"))
    return out


def _prior_distance(T: np.ndarray, P: np.ndarray, sm: np.ndarray, sr: np.ndarray) -> tuple[float, float, float]:
    """(sigma units: largest |component| / sigma, position difference m, rotation difference rad)."""
    dt = T[:3, 3] - P[:3, 3]
    dr = geometry.matrix_to_rotvec(T[:3, :3] @ P[:3, :3].T)
    z = np.concatenate([np.abs(dt) / sm, np.abs(dr) / sr])
    z = z[np.isfinite(z)]
    return (float(z.max()) if len(z) else 0.0), float(np.linalg.norm(dt)), float(np.linalg.norm(dr))


def _raw_prior_values(pj: ParsedJob) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    for t in pj.raw.get("transformations", []) if isinstance(pj.raw, dict) else []:
        if isinstance(t, dict) and isinstance(t.get("name"), str):
            v = t.get("prior_value") if t.get("prior_value") is not None else t.get("value")
            if isinstance(v, list) and v and all(isinstance(x, int | float) for x in v):
                out[t["name"]] = [float(x) for x in v]
    return out


def prior_gates(pj: ParsedJob, sol: Solution, mp: Mapping,
                poses: dict[int, tuple[np.ndarray, str | None]], gates: dict[str, Any]) -> list[Gate]:
    """Per camera whose pose has a soft prior (a pose guess): how far the solved pose is from it, in
    the guess's own sigmas; beyond the limit, the likeliest cause by trying the usual mistakes."""
    lim = _thr(gates, "max_prior_sigma")
    if lim is None:
        return []
    raw = _raw_prior_values(pj)
    cams = {name: k for k, (_, name) in poses.items() if name is not None}
    priors = {name: pj.poses[name] for name in cams
              if name in pj.poses and pj.poses[name].prior_T is not None and name in mp.pose}
    out: list[Gate] = []
    for name, spec in priors.items():
        T = sol.problem.poses[mp.pose[name]].T
        assert spec.prior_T is not None and spec.sigma_m is not None and spec.sigma_rad is not None
        sm, sr = spec.sigma_m, spec.sigma_rad
        z, dpos, drot = _prior_distance(T, spec.prior_T, sm, sr)
        cam = pj.cams[cams[name]].name
        detail = (f"{cam}: solved pose {z:.1f} sigma from its pose guess "
                  f"({dpos:.3f} m, {math.degrees(drot):.1f} deg)")
        if z > lim:
            detail += "; " + _cause(name, T, spec.prior_T, sm, sr, lim, raw.get(name), priors, pj, cams)
        out.append(Gate(name="max_prior_sigma", value=z, threshold=lim, passed=z <= lim,
                        camera=cam, detail=detail))
    bad = [g for g in out if not g.passed]
    if len(bad) >= max(2, len(out) // 2 + 1):   # most guesses off, none explained: a shared mistake
        for g in bad:
            if g.detail and "likely cause" not in g.detail:
                g.detail = g.detail.split("; ")[0] + (
                    f"; likely cause: {len(bad)} of {len(out)} cameras are off their guesses, so the "
                    "guesses share a mistake: T_cam_ref written instead of T_ref_cam (invert them), "
                    "degrees instead of radians, or a wrong reference frame")
    rot_lim = _thr(gates, "max_prior_rotation_rad")
    if rot_lim is None:
        return out
    for name in priors:
        v = raw.get(name)
        if v is None or len(v) != 6:
            continue
        norm = float(np.linalg.norm(v[3:]))
        cam = pj.cams[cams[name]].name
        out.append(Gate(name="max_prior_rotation_rad", value=norm, threshold=rot_lim,
                        passed=norm <= rot_lim, camera=cam,
                        detail=None if norm <= rot_lim else
                        f"{cam}: pose guess rotation vector {[round(x, 3) for x in v[3:]]} has norm "
                        f"{norm:.1f} > 2 pi: likely cause: degrees; write the rotation in radians"))
    return out


#: a quarter turn of the guess about the optical axis is named only when it fits this well (a right
#: guess is within ~2 sigma of the solved pose on the simulated nights)
QUARTER_TURN_FIT_SIGMA = 2.0


def _cause(name: str, T: np.ndarray, P: np.ndarray, sm: np.ndarray, sr: np.ndarray, lim: float,
           raw: list[float] | None, priors: dict[str, Any], pj: ParsedJob, cams: dict[str, int]) -> str:
    tries: list[tuple[float, str]] = []
    zi, _, _ = _prior_distance(T, geometry.invert(P), sm, sr)
    tries.append((zi, f"it fits the INVERSE of the guess ({zi:.1f} sigma): the guess looks like "
                      "T_cam_ref; write T_ref_cam (camera to reference) or invert it"))
    if raw is not None and len(raw) == 6:
        rv = np.asarray(raw[3:], dtype=float)
        Pd = geometry.rt_to_T(np.concatenate([raw[:3], np.radians(rv)]))
        zd, _, _ = _prior_distance(T, Pd, sm, sr)
        if np.linalg.norm(rv) > 2 * math.pi:
            zd = min(zd, lim)
        tries.append((zd, f"its rotation vector {[round(x, 3) for x in rv]} looks like degrees "
                          "(norm > 2 pi or fits when read as degrees): write radians"))
    for other, spec in priors.items():
        if other == name:
            continue
        zo, _, _ = _prior_distance(T, spec.prior_T, sm, sr)
        tries.append((zo, f"it sits where the guess of {pj.cams[cams[other]].name} is "
                          f"({zo:.1f} sigma): camera_id swapped or wrong in rig.json?"))
    best = min(tries, key=lambda t: t[0]) if tries else None
    if best is None or best[0] > lim:   # only then a quarter turn (rarer than the mistakes above)
        tries = []
        for k in (1, 2, 3):   # the camera turned about its optical axis by a quarter turn or two
            Py = P.copy()
            Py[:3, :3] = P[:3, :3] @ geometry.rotvec_to_matrix([0.0, 0.0, k * math.pi / 2])
            zy, _, _ = _prior_distance(T, Py, sm, sr)
            tries.append((zy, f"it fits the guess turned by {(90, 180, -90)[k - 1]} deg about the "
                              f"optical axis ({zy:.1f} sigma): the guess's yaw (or the camera's "
                              "mounting) is off by a quarter turn; fix the pose guess rotation"))
        best = min(tries, key=lambda t: t[0])
        if best[0] > QUARTER_TURN_FIT_SIGMA:   # a loose fit is no explanation of a turn
            best = None
    if best is not None and best[0] <= lim:   # a mistake that explains the solved pose
        return "likely cause: " + best[1]
    return ("check the pose guess (T_ref_cam, metres, radians) and the camera_id; or the data of "
            "this camera does not fit (see its outliers)")


def noise_gate(pj: ParsedJob, sol: Solution, gates: dict[str, Any]) -> list[Gate]:
    """RMS of the whitened residuals (sqrt of the variance factor) against 1: the residuals against
    the point noise the filter and merge measured. Only for ir_data jobs (images have no measured
    noise)."""
    lim = _thr(gates, "max_noise_ratio")
    if lim is None or not any(isinstance(b, IrDataBlock) for b in pj.job.data):
        return []
    s2 = float(sol.sigma2)
    v = math.sqrt(s2) if np.isfinite(s2) and s2 >= 0 else None
    ok = v is not None and v <= lim
    return [Gate(name="max_noise_ratio", value=v, threshold=lim, passed=ok,
                 detail=(f"residuals are {v:.2f} times the measured point noise" if v is not None
                         else "variance factor not available") + (
                     "" if ok else ": a wrong local minimum, wrong pose guesses or a wrong camera "
                     "model; give better pose guesses or --init-from an earlier result"))]


def crossval_gate(cv: dict[str, Any], gates: dict[str, Any]) -> list[Gate]:
    """Cross-validation: measured disagreement of the two halves over the disagreement their own
    sigmas predict (positions and projections pooled over cameras; the larger)."""
    lim = _thr(gates, "max_crossval_ratio")
    if lim is None:
        return []
    ratios = [r for r in (cv.get("position_ratio"), cv.get("projection_ratio")) if r is not None]
    if not ratios:
        return [Gate(name="max_crossval_ratio", value=None, threshold=lim, passed=True,
                     detail="no prediction available (fewer than two cameras with a covariance)")]
    v = float(max(ratios))
    worst = max(cv.get("cameras", []), key=lambda c: c.get("position_difference_mm") or 0, default=None)
    where = (f"; largest: {worst['camera']} {worst['position_difference_mm']:.1f} mm apart"
             if worst else "")
    stuck = [h for h, ok in zip("AB", cv.get("converged") or [], strict=False) if ok is False]
    if stuck:   # a half that did not converge: its disagreement is not noise either
        where += f"; half {' and '.join(stuck)} did not converge"
    # a half that did not converge cannot confirm the sigmas, whatever its ratio (a camera knocked
    # midway on the 6-camera hand rig: ratio 2.07 below the limit, half B at max_iterations)
    ok = v <= lim and not stuck
    return [Gate(name="max_crossval_ratio", value=v, threshold=lim, passed=ok,
                 detail=f"halves disagree {v:.2f} x what their sigmas predict{where}" + (
                     "" if ok else ": the sigmas are not real (something changed during the "
                     "night, or the model does not fit)"))]


def frame_gate(pj: ParsedJob, sol: Solution, mp: Mapping, requested: str | None, derived: str,
               gates: dict[str, Any]) -> list[Gate]:
    """The reference frame of the result is the one asked for: every anchor the job's
    ``reference_frame`` names is present, and the solved rig as a whole sits on its pose guesses
    (rigid offset of the solved camera poses from the guesses, in guess sigmas / sqrt(n))."""
    lim = _thr(gates, "max_frame_sigma")
    if lim is None:
        return []
    text = (requested or "").lower()
    missing = []
    if "floor" in text and "floor" not in derived:
        missing.append("floor plane (no board sequence has height_m)")
    if "prior" in text and "prior" not in derived:
        missing.append("pose priors (no transformation has a prior)")
    if missing:
        return [Gate(name="max_frame_sigma", value=None, threshold=lim, passed=False,
                     detail=f"the job asks for '{requested}' but has no {', '.join(missing)}, "
                            "so the solved frame is not the one asked for")]
    names = [n for n, s in pj.poses.items() if s.prior_T is not None and n in mp.pose and not s.constant]
    if len(names) < 2:
        return [Gate(name="max_frame_sigma", value=0.0, threshold=lim, passed=True,
                     detail=f"frame: {derived}")]
    Ts = np.array([sol.problem.poses[mp.pose[n]].T for n in names])
    Ps = np.array([pj.poses[n].prior_T for n in names])
    sm = float(np.median([np.median(pj.poses[n].sigma_m) for n in names]))  # type: ignore[arg-type]
    sr = float(np.median([np.median(pj.poses[n].sigma_rad) for n in names]))  # type: ignore[arg-type]
    ell = float(np.sqrt(np.mean(np.sum((Ps[:, :3, 3] - Ps[:, :3, 3].mean(0)) ** 2, axis=1)))) or 1.0
    G = geometry.rigid_fit(Ts[:, :3, 3], Ts[:, :3, :3], Ps[:, :3, 3], Ps[:, :3, :3], ell)
    n = math.sqrt(len(names))
    c = Ts[:, :3, 3].mean(0)
    shift = float(np.linalg.norm(G[:3, :3] @ c + G[:3, 3] - c))   # of the rig's centroid
    ang = float(np.linalg.norm(geometry.matrix_to_rotvec(G[:3, :3])))
    v = max(shift / (sm / n), ang / (sr / n))
    ok = v <= lim
    return [Gate(name="max_frame_sigma", value=v, threshold=lim, passed=ok,
                 detail=f"solved rig is {shift:.3f} m / {math.degrees(ang):.1f} deg off its pose "
                        f"guesses as a whole ({v:.1f} sigma of their mean)" + (
                            "" if ok else ": the frame is not the one asked for (the floor "
                            "constraint fights the guesses, or the guesses share a mistake)"))]


def principal_point_gates(cams: list[ResultCamera], gates: dict[str, Any]) -> list[Gate]:
    """The solved principal point lies on the sensor (0..width, 0..height): one off it means
    points outside the image were fed in (or a wrong model); only for cameras with a known size."""
    lim = _thr(gates, "max_principal_point_off_px")
    if lim is None:
        return []
    out: list[Gate] = []
    for c in cams:
        names = dict(zip(c.params, c.values, strict=False))
        u0, v0 = (names.get("u0", names.get("cx")), names.get("v0", names.get("cy")))
        if u0 is None or v0 is None or not c.image_width or not c.image_height:
            continue
        off = max(0.0, -u0, u0 - c.image_width, -v0, v0 - c.image_height)
        out.append(Gate(name="max_principal_point_off_px", value=off, threshold=lim, passed=off <= lim,
                        camera=c.name, detail=None if off <= lim else
                        f"{c.name}: principal point ({u0:.1f}, {v0:.1f}) px is off its "
                        f"{c.image_width} x {c.image_height} sensor: points outside the image "
                        "(wrong sensor size in rig.json, corrupt coordinates) or a wrong model"))
    return out
