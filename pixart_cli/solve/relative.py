"""Gauge-free (relative) uncertainty of the camera poses: the covariance of the rig's shape.

A solve's reference frame is fixed only by what anchors it (soft pose priors, a constant
transform, the floor plane of flat board poses), so the absolute pose covariance contains the
uncertainty of the frame as a whole, common to every camera (with 0.1 m pose priors ~60 mm). The
relative covariance removes the common rigid motion of the whole rig:

    Sigma_rel = (I - P) Sigma (I - P)^T,   P = J (J^T W J)^-1 J^T W

``Sigma`` (6N, 6N) the joint covariance of the N camera poses ``[dt, dr]`` (left perturbation
``t <- t + dt``, ``R <- Exp(dr) R``, reference axes, m and rad), ``J`` (6N, d) the rigid motions of the
whole rig, rows ``J_i = [[I, -[p_i - c]x], [0, I]]`` for camera i at ``p_i`` (``c`` the centroid),
restricted to the ``d`` removed degrees of freedom, and ``W`` the metric of the alignment: per camera
``diag(1, 1, 1, l^2, l^2, l^2)`` (1/m^2 for positions; a rotation weighs as the displacement it
gives at the rig's size ``l``, the RMS distance of the cameras from their centroid). ``I - P`` is
the linearisation of "express the poses relative to their best rigid alignment in that metric",
so ``Sigma_rel`` is the covariance of what is left after aligning a calibration to the truth (or
to another calibration) with :func:`rigid_fit`.

Which motions are removed: all six (``RIGID6``), unless the frame is tied to the floor by flat
board poses at a known height, which fixes roll and pitch: then x, y, z and yaw (``FLOOR4``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from pixart_cli.geometry import FLOOR4, RIGID6, rigid_fit
from pixart_cli.solver import Solution

__all__ = ["FLOOR4", "RIGID6", "rigid_fit", "RelativePoses", "relative_poses", "rigid_basis", "residual_map"]

log = logging.getLogger(__name__)

COMPONENTS = ("tx", "ty", "tz", "rx", "ry", "rz")
MIN_LENGTH_M = 0.01   # floor of the length scale (a single camera, or cameras at one point)

DEFINITION = ("covariance of the camera poses after removing the common rigid motion of the whole "
              "rig: Sigma_rel = (I - P) Sigma (I - P)^T, P the projection onto the removed rigid "
              "motions in the metric diag(1/m^2 per position axis, l^2 per rotation axis), l the "
              "RMS distance of the cameras from their centroid (docs/conventions.md)")


def length_scale(p: np.ndarray) -> float:
    """RMS distance (m) of positions ``p`` (N, 3) from their centroid, at least MIN_LENGTH_M."""
    p = np.asarray(p, dtype=float).reshape(-1, 3)
    if len(p) < 2:
        return 1.0
    return max(float(np.sqrt(np.mean(np.sum((p - p.mean(0)) ** 2, axis=1)))), MIN_LENGTH_M)


def rigid_basis(p: np.ndarray, removed: tuple[str, ...] = RIGID6) -> np.ndarray:
    """(6N, d) columns: how the N poses ``[dt, dr]`` at positions ``p`` (N, 3) move under a small
    rigid motion ``[dtau, dtheta]`` of the whole rig about the centroid, restricted to ``removed``."""
    p = np.asarray(p, dtype=float).reshape(-1, 3)
    q = p - p.mean(0)
    n = len(p)
    J = np.zeros((6 * n, 6))
    for i, (x, y, z) in enumerate(q):
        J[6 * i:6 * i + 3, :3] = np.eye(3)
        J[6 * i:6 * i + 3, 3:] = -np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
        J[6 * i + 3:6 * i + 6, 3:] = np.eye(3)
    return J[:, [COMPONENTS.index(c) for c in removed]]


def metric(n: int, ell: float) -> np.ndarray:
    """(6N,) diagonal of the alignment metric W."""
    return np.tile(np.r_[np.ones(3), np.full(3, ell * ell)], n)


def residual_map(p: np.ndarray, removed: tuple[str, ...] = RIGID6, ell: float | None = None
                 ) -> np.ndarray:
    """(6N, 6N) ``I - P``: pose perturbations to what is left after the best rigid alignment."""
    p = np.asarray(p, dtype=float).reshape(-1, 3)
    ell = length_scale(p) if ell is None else ell
    J = rigid_basis(p, removed)
    w = metric(len(p), ell)
    JW = J.T * w
    H = JW @ J
    P = J @ np.linalg.lstsq(H, JW, rcond=None)[0]
    return np.eye(6 * len(p)) - P


@dataclass
class RelativePoses:
    """Relative pose covariance of the cameras a solve gives a pose covariance for.

    ``cams`` job camera indices (N,), ``names`` their names, ``p`` (N, 3) positions m, ``R``
    (N, 3, 3) rotations (camera to reference), ``removed`` the rigid components removed, ``ell``
    the metric's length scale m, ``Q`` (6N, 6N) = I - P, ``cols`` the covariance rows of the free
    pose parameters used, ``S`` (6N, len(cols)) their selection (zero rows for constant poses),
    ``cov`` (6N, 6N) the relative covariance."""

    cams: list[int]
    names: list[str]
    p: np.ndarray
    R: np.ndarray
    removed: tuple[str, ...]
    ell: float
    Q: np.ndarray
    cols: list[int]
    S: np.ndarray
    cov: np.ndarray

    def block(self, i: int) -> np.ndarray:
        """(6, 6) relative covariance of the i-th camera (of ``cams``)."""
        return self.cov[6 * i:6 * i + 6, 6 * i:6 * i + 6]

    def with_intrinsics(self, sol: Solution, rows: list[int], i: int) -> np.ndarray:
        """(k+6, k+6) joint covariance of the intrinsics at covariance ``rows`` and the relative
        pose of camera i: ``[K; Q_i S] C [K; Q_i S]^T`` (so their correlation is kept)."""
        C = np.asarray(sol.covariance, dtype=float)
        allc = list(rows) + self.cols
        sub = C[np.ix_(allc, allc)]
        k = len(rows)
        A = np.zeros((k + 6, len(allc)))
        A[:k, :k] = np.eye(k)
        A[k:, k:] = self.Q[6 * i:6 * i + 6] @ self.S
        out = A @ sub @ A.T
        return 0.5 * (out + out.T)


def removed_for(floor_anchored: bool) -> tuple[str, ...]:
    """The rigid motions that do not change the data given what anchors the frame."""
    return FLOOR4 if floor_anchored else RIGID6


def relative_poses(sol: Solution, poses: dict[int, tuple[np.ndarray, str | None]],
                   names: dict[int, str], constant: set[str], removed: tuple[str, ...] = RIGID6,
                   p_ref: np.ndarray | None = None, ell: float | None = None,
                   only: set[int] | None = None) -> RelativePoses | None:
    """The relative covariance over every camera whose pose is one inverted global transform that
    is free with a finite covariance, or constant (zero covariance). ``poses``: job camera index ->
    (T_ref_cam, pose name or None) (``solve.stage.camera_poses``); ``constant``: names of constant
    poses. ``p_ref`` / ``ell``: positions and length scale defining P (default: this solve's), so two
    solves can share one P (``p_ref`` in the order of the cameras used); ``only``: consider only
    these camera indices. None with fewer than two such cameras."""
    idx = {n: i for i, n in enumerate(sol.param_names)}
    C = np.asarray(sol.covariance, dtype=float)
    cams: list[int] = []
    rows: list[list[int] | None] = []
    for k in sorted(poses):
        T, name = poses[k]
        if name is None or (only is not None and k not in only):
            continue
        if name in constant:
            cams.append(k)
            rows.append(None)
            continue
        r = [idx.get(f"pose:{name}.{c}", -1) for c in COMPONENTS]
        if min(r) < 0 or not np.all(np.isfinite(C[np.ix_(r, r)])):
            continue
        cams.append(k)
        rows.append(r)
    cols = sorted({c for rr in rows if rr is not None for c in rr})
    if len(cams) < 2 or not cols or not np.all(np.isfinite(C[np.ix_(cols, cols)])):
        return None
    pos = {c: j for j, c in enumerate(cols)}
    n = len(cams)
    S = np.zeros((6 * n, len(cols)))
    for i, rr in enumerate(rows):
        if rr is not None:
            for a, c in enumerate(rr):
                S[6 * i + a, pos[c]] = 1.0
    p = np.array([poses[k][0][:3, 3] for k in cams])
    R = np.array([poses[k][0][:3, :3] for k in cams])
    pr = p if p_ref is None else np.asarray(p_ref, dtype=float)
    ell = length_scale(pr) if ell is None else ell
    Q = residual_map(pr, removed, ell)
    Sig = S @ C[np.ix_(cols, cols)] @ S.T
    cov = Q @ Sig @ Q.T
    cov = 0.5 * (cov + cov.T)
    return RelativePoses(cams, [names[k] for k in cams], p, R, removed, ell, Q, cols, S, cov)


def sigmas(block: np.ndarray) -> tuple[list[float], list[float]]:
    """(position sigmas (3,) m, rotation sigmas (3,) rad) of a (6, 6) covariance."""
    d = np.sqrt(np.clip(np.diag(block), 0.0, None))
    return d[:3].tolist(), d[3:].tolist()
