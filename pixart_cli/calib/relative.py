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

from pixart_cli.solver import Solution

log = logging.getLogger(__name__)

RIGID6 = ("tx", "ty", "tz", "rx", "ry", "rz")
FLOOR4 = ("tx", "ty", "tz", "rz")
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
    (T_ref_cam, pose name or None) (``stages.solve.camera_poses``); ``constant``: names of constant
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


def rigid_fit(pa: np.ndarray, Ra: np.ndarray, pb: np.ndarray, Rb: np.ndarray, ell: float,
              removed: tuple[str, ...] = RIGID6, *, wp: np.ndarray | None = None,
              wr: np.ndarray | None = None) -> np.ndarray:
    """The rigid motion G (4, 4) minimising ``sum |pb - (R pa + t)|^2 + l^2/2 |Rb - R Ra|_F^2`` (the
    metric of :func:`residual_map`: for small angles ``|Rb - R Ra|_F^2 = 2 |dtheta|^2``), over all
    rotations (``RIGID6``) or rotations about z only (``FLOOR4``). ``pa``, ``pb`` (N, 3), ``Ra``,
    ``Rb`` (N, 3, 3). Apply as ``G @ T_a`` to bring calibration a onto b.

    Optional per-camera weights (N,): ``wp`` on the position terms and ``wr`` on the orientation
    terms, i.e. ``sum wp_n |pb_n - (R pa_n + t)|^2 + l^2/2 sum wr_n |Rb_n - R Ra_n|_F^2`` (the
    centroids become ``wp``-weighted means); None is all ones (exactly the unweighted fit)."""
    pa, pb = np.asarray(pa, dtype=float), np.asarray(pb, dtype=float)
    if wp is None:
        ca, cb = pa.mean(0), pb.mean(0)
        M = (pb - cb).T @ (pa - ca)
    else:
        wp = np.asarray(wp, dtype=float)
        w = wp / wp.sum()
        ca, cb = w @ pa, w @ pb
        M = ((pb - cb) * wp[:, None]).T @ (pa - ca)
    if wr is None:
        M = M + 0.5 * ell * ell * np.einsum("nij,nkj->ik", Rb, Ra)
    else:
        M = M + 0.5 * ell * ell * np.einsum("n,nij,nkj->ik", np.asarray(wr, dtype=float), Rb, Ra)
    if tuple(removed) == RIGID6:
        U, _, Vt = np.linalg.svd(M)
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
        Rg = U @ D @ Vt
    elif tuple(removed) == FLOOR4:
        th = np.arctan2(M[1, 0] - M[0, 1], M[0, 0] + M[1, 1])
        c, s = np.cos(th), np.sin(th)
        Rg = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    else:
        raise ValueError(f"rigid_fit: unsupported set of removed motions {removed}")
    G = np.eye(4)
    G[:3, :3] = Rg
    G[:3, 3] = cb - Rg @ ca
    return G
