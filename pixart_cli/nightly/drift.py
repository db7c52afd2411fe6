"""Drift between two calibrations: a robust rigid alignment and a per-camera judgement.

The two sets of camera poses are related by a rigid motion (each solve fixes its reference frame
only through soft pose priors), which is fitted robustly (leave-one-out, then a refit on the
cameras that agree) by a weighted :func:`pixart_cli.geometry.rigid_fit` on camera positions
and orientations. Each camera's remaining change is measured in mm and deg and in combined sigmas
of the two solves: their relative (gauge-free) pose sigmas, which the solve computes with the
common rigid motion of the whole rig removed (solve/relative.py), combined as
sqrt(sigma_old^2 + sigma_new^2) per axis. Used by ``nightly.stage`` (docs/nightly_localize.md).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pixart_cli.cameras import MODELS
from pixart_cli.geometry import matrix_to_rotvec, rigid_fit
from pixart_cli.models.nightly import CameraDrift, NightlyGates
from pixart_cli.models.result import ResultCamera

log = logging.getLogger(__name__)


@dataclass
class PoseSet:
    """Camera poses of one calibration: ``names`` (N,), positions ``p`` (N, 3) m, rotations ``R``
    (N, 3, 3) (camera to reference), per-axis sigmas ``sp`` (N, 3) m and ``sr`` (N, 3) rad along /
    about the reference axes, relative to the rig where the result gives them (:func:`pose_set`),
    0 where it gives none."""

    names: list[str]
    p: np.ndarray
    R: np.ndarray
    sp: np.ndarray
    sr: np.ndarray


def pose_set(cameras: Sequence[ResultCamera]) -> PoseSet:
    """The poses and per-axis sigmas of a result's cameras. The sigmas are the cameras' relative
    ones (``relative_position_sigma_m`` / ``relative_rotation_sigma_rad``: the pose uncertainty
    with the common rigid motion of the whole rig removed, computed by the solve), since the
    drift is judged after a rigid alignment; a camera without them (a result written before they
    existed) falls back to its absolute sigmas, which are larger (more conservative)."""
    names, ps, Rs, sps, srs = [], [], [], [], []
    for cam in cameras:
        T = np.asarray(cam.T_ref_cam, dtype=float)
        names.append(cam.name)
        ps.append(T[:3, 3])
        Rs.append(T[:3, :3])
        if cam.relative_position_sigma_m is not None and cam.relative_rotation_sigma_rad is not None:
            sd = np.r_[cam.relative_position_sigma_m, cam.relative_rotation_sigma_rad]
        elif cam.pose_covariance is not None:
            sd = np.sqrt(np.clip(np.diag(np.asarray(cam.pose_covariance, dtype=float)), 0.0, None))
        else:
            sd = np.r_[cam.position_sigma_m or [0.0] * 3, cam.rotation_sigma_rad or [0.0] * 3]
        sd = np.asarray(sd, dtype=float)
        sps.append(sd[:3])
        srs.append(sd[3:])
    return PoseSet(names, np.array(ps).reshape(-1, 3), np.array(Rs).reshape(-1, 3, 3),
                   np.array(sps).reshape(-1, 3), np.array(srs).reshape(-1, 3))


def fit(old: PoseSet, new: PoseSet, m: np.ndarray, wp: np.ndarray,
        wr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigid (R (3, 3), t (3,) m) bringing ``old`` onto ``new`` over the cameras selected by ``m``
    (a boolean or index array), minimising ``sum wp |p_new - (R p_old + t)|^2 + sum wr
    |R_new - R R_old|_F^2``: :func:`rigid_fit` with ``l = 1`` and orientation weights ``2 wr``
    (its orientation term carries ``l^2 / 2``)."""
    G = rigid_fit(old.p[m], old.R[m], new.p[m], new.R[m], 1.0, wp=wp[m], wr=2.0 * wr[m])
    return G[:3, :3], G[:3, 3]


def residuals(old: PoseSet, new: PoseSet, R: np.ndarray, t: np.ndarray,
              gates: NightlyGates) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per camera after the alignment (R, t): position change (N,) m, rotation change (N,) rad,
    significance (N,) (the larger of the position and rotation changes in combined sigmas)."""
    dp = new.p - (old.p @ R.T + t)
    dR = np.einsum("nij,nkj->nik", new.R, R @ old.R)  # R_new (R R_old)^T
    dr = matrix_to_rotvec(dR).reshape(-1, 3)
    sp, sr = _combined(old, new, gates)
    sig = np.maximum(np.linalg.norm(dp / sp, axis=1), np.linalg.norm(dr / sr, axis=1))
    return np.linalg.norm(dp, axis=1), np.linalg.norm(dr, axis=1), sig


def weights(old: PoseSet, new: PoseSet, gates: NightlyGates) -> tuple[np.ndarray, np.ndarray]:
    """Per-camera fit weights (N,): inverse mean combined variance of position (1/m^2) and half
    that of rotation (1/rad^2), each variance floored at the gates' sigma floor."""
    floor_p, floor_r = gates.sigma_floor_mm / 1000.0, np.radians(gates.sigma_floor_deg)
    vp = np.maximum(np.mean(old.sp**2 + new.sp**2, axis=1), floor_p**2)
    vr = np.maximum(np.mean(old.sr**2 + new.sr**2, axis=1), floor_r**2)
    return 1.0 / vp, 0.5 / vr


def align(old: PoseSet, new: PoseSet, gates: NightlyGates) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rigid motion (R, t) bringing ``old`` onto ``new`` robustly to one moved camera, and the
    cameras it was fitted on (N,) bool. With one camera none is fitted (the priors anchor both
    frames); with two, a plain fit (it cannot tell which moved); with three or more, the
    leave-one-out fit whose included cameras agree best, then refits on the cameras below
    ``gates.drift_sigmas`` until the set is stable."""
    n = len(old.names)
    wp, wr = weights(old, new, gates)
    inl = np.ones(n, dtype=bool)
    if n == 1:
        return np.eye(3), np.zeros(3), inl
    if n == 2:
        R, t = fit(old, new, inl, wp, wr)
        return R, t, inl
    best: tuple[float, int] | None = None
    for k in range(n):
        m = np.arange(n) != k
        Rk, tk = fit(old, new, m, wp, wr)
        sig = residuals(old, new, Rk, tk, gates)[2]
        cost = float(np.sum(sig[m] ** 2))
        if best is None or cost < best[0]:
            best = (cost, k)
    assert best is not None
    inl = np.arange(n) != best[1]
    for _ in range(5):
        R, t = fit(old, new, inl, wp, wr)
        sig = residuals(old, new, R, t, gates)[2]
        nxt = sig < gates.drift_sigmas
        if nxt.sum() < 2 or np.array_equal(nxt, inl):
            break
        inl = nxt
    R, t = fit(old, new, inl, wp, wr)
    return R, t, inl


def intrinsics_change(old: ResultCamera, new: ResultCamera,
                      gates: NightlyGates) -> tuple[list[str], float | None]:
    """Intrinsics of one camera that changed by more than ``gates.intrinsics_sigmas`` combined
    sigmas ``sqrt(sigma_old^2 + sigma_new^2)``, and the largest change in those sigmas. Only
    parameters with a sigma in both solves count (a held or undetermined one has none); a changed
    model or parameter list is not comparable (([], None))."""
    if old.model != new.model or len(old.values) != len(new.values):
        return [], None
    names = list(new.params) or list(MODELS[new.model].params if new.model in MODELS else [])
    if len(names) != len(new.values):
        names = [f"p{i}" for i in range(len(new.values))]
    changed, worst = [], None
    for i, name in enumerate(names):
        so, sn = old.sigma[i] if i < len(old.sigma) else None, new.sigma[i] if i < len(new.sigma) else None
        if so is None or sn is None or not (so > 0 or sn > 0):
            continue
        z = abs(new.values[i] - old.values[i]) / float(np.hypot(so, sn))
        worst = z if worst is None else max(worst, z)
        if z > gates.intrinsics_sigmas:
            changed.append(name)
    return changed, worst


def offsets(ref_cams: Sequence[ResultCamera], cams: Sequence[ResultCamera],
            gates: NightlyGates) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each common camera's position in ``cams`` relative to ``ref_cams`` after the robust rigid
    alignment (:func:`align`) of ``cams`` onto ``ref_cams``: name -> (offset (3,) mm along the
    reference axes, combined relative sigma (3,) mm). For the trend plot of the report."""
    by_new = {c.name: c for c in ref_cams}
    common = [c for c in cams if c.name in by_new]
    if not common:
        return {}
    old = pose_set(common)
    new = pose_set([by_new[c.name] for c in common])
    R, t, _ = align(old, new, gates)
    dp = (old.p @ R.T + t) - new.p
    sp = np.hypot(old.sp, new.sp)
    return {c.name: (dp[i] * 1000.0, sp[i] * 1000.0) for i, c in enumerate(common)}


def compare(old_cams: Sequence[ResultCamera], new_cams: Sequence[ResultCamera],
            gates: NightlyGates) -> list[CameraDrift]:
    """Per camera drift between two calibrations, after a rigid alignment robust to one moved
    camera (:func:`align`), and the intrinsics that changed beyond their sigmas
    (:func:`intrinsics_change`).

    Only cameras present in both are judged (by name). Each camera's change is judged against
    the combined relative sigmas of the two solves (:func:`pose_set`): a solve whose frame is
    anchored only loosely has large absolute sigmas that say nothing about one camera moving
    against the others. ``sigma_mm`` / ``sigma_deg`` are the combined sigmas along the shift and
    about the turn (the change divided by its Mahalanobis distance).
    """
    by_new = {c.name: c for c in new_cams}
    common = [c for c in old_cams if c.name in by_new]
    if not common:
        return []
    old = pose_set(common)
    new = pose_set([by_new[c.name] for c in common])
    R, t, inl = align(old, new, gates)
    dpos, drot, sig = residuals(old, new, R, t, gates)
    sp, sr = _combined(old, new, gates)
    dp = new.p - (old.p @ R.T + t)
    dr = matrix_to_rotvec(np.einsum("nij,nkj->nik", new.R, R @ old.R)).reshape(-1, 3)
    out = []
    for i, cam in enumerate(common):
        mm, deg = float(dpos[i] * 1000.0), float(np.degrees(drot[i]))
        moved = bool(sig[i] >= gates.drift_sigmas and (mm > gates.drift_mm or deg > gates.drift_deg))
        changed, zi = intrinsics_change(cam, by_new[cam.name], gates)
        out.append(CameraDrift(
            camera=cam.name, drift_mm=round(mm, 3), drift_deg=round(deg, 4),
            significance=round(float(sig[i]), 2), moved=moved, in_alignment=bool(inl[i]),
            sigma_mm=round(_along(dp[i], sp[i]) * 1000.0, 3),
            sigma_deg=round(float(np.degrees(_along(dr[i], sr[i]))), 4),
            intrinsics_changed=changed,
            intrinsics_significance=None if zi is None else round(zi, 2)))
    return out


def _combined(old: PoseSet, new: PoseSet, gates: NightlyGates) -> tuple[np.ndarray, np.ndarray]:
    """Combined per-axis relative sigmas (N, 3) of position (m) and rotation (rad), floored."""
    floor_p, floor_r = gates.sigma_floor_mm / 1000.0, np.radians(gates.sigma_floor_deg)
    return (np.maximum(np.hypot(old.sp, new.sp), floor_p),
            np.maximum(np.hypot(old.sr, new.sr), floor_r))


def _along(d: np.ndarray, s: np.ndarray) -> float:
    """The sigma of a per-axis (diagonal) distribution along the direction of ``d``:
    ``|d| / |d / s|`` (the mean sigma when ``d`` is zero)."""
    n = float(np.linalg.norm(d))
    if n == 0.0:
        return float(np.mean(s))
    return n / float(np.linalg.norm(d / s))
