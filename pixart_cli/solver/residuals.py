"""Whitened residuals and their analytic Jacobians (docs/solver.md).

Observation residual, 2 per point: ``r = (uv_observed - project(X_cam)) / sigma`` with
``X_cam = A_1 ... A_n X_board``, ``A_i = T_i`` (direct) or ``T_i^-1``. The Jacobians are with respect
to the perturbation ``delta = [dt, dr]`` of each transform: ``t <- t + dt``, ``R <- Exp(dr) R``.

For link i with the point ``p`` entering it and the rotation ``Rpre`` of the links before it:

- direct ``A p = R p + t``:       d(A p)/d(dt, dr) = ``[I, -[R p]x]``
- inverse ``A p = R^T (p - t)``:  d(A p)/d(dt, dr) = ``[-R^T, R^T [p - t]x]``

and ``dX_cam/d delta_i = Rpre @ that``. Priors (whitened): intrinsics ``(v - mean)/sigma``; poses
``(t - t_p)/sigma_m`` (d/d dt = I/sigma) and ``log(R_p^T R)/sigma_rad``
(d/d dr = Jr^-1(phi) R^T / sigma).

Invalid (unprojectable) points get zero residual and zero Jacobian.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from pixart_cli.geometry import matrix_to_rotvec, skew
from pixart_cli.solver.layout import PLANAR_COLUMNS, Layout, State

log = logging.getLogger(__name__)


@dataclass
class BlockEval:
    """Evaluation of one block: ``r`` (M,2) whitened residual (0 where invalid or unused),
    ``valid`` (M,) projectable, ``Jg`` (M,2,len(gcols)) d r / d global, ``Js`` (M,2,dof)
    d r / d board frame (None when the sequence is constant or jac=False)."""

    r: np.ndarray
    valid: np.ndarray
    Jg: np.ndarray | None
    Js: np.ndarray | None


def jr_inv(phi: np.ndarray) -> np.ndarray:
    """Inverse right Jacobian of SO(3) at rotation vector ``phi`` (3,), (3,3):
    ``log(Exp(phi) Exp(d)) ~ phi + Jr^-1(phi) d``."""
    th = float(np.linalg.norm(phi))
    K = skew(phi)
    if th < 1e-5:
        return np.eye(3) + 0.5 * K + (K @ K) / 12.0
    c = 1.0 / th**2 - (1.0 + np.cos(th)) / (2.0 * th * np.sin(th))
    return np.eye(3) + 0.5 * K + c * (K @ K)


def _rot(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """R p for R (3,3) or (M,3,3) and p (M,3) -> (M,3)."""
    if R.ndim == 2:
        return p @ R.T
    return (R @ p[:, :, None])[:, :, 0]


def _local_jac(R: np.ndarray, t: np.ndarray, p: np.ndarray, direct: bool) -> np.ndarray:
    """d(A p)/d(dt, dr), (M,3,6); R (3,3) or (M,3,3), t (3,) or (M,3), p (M,3)."""
    m = len(p)
    J = np.empty((m, 3, 6))
    if direct:
        Rp = _rot(R, p)
        J[:, :, :3] = np.eye(3)
        J[:, :, 3:] = -skew(Rp)
    else:
        Rt = np.swapaxes(R, -1, -2)
        J[:, :, :3] = -np.broadcast_to(Rt, (m, 3, 3))
        J[:, :, 3:] = Rt @ skew(p - t)
    return J


def evaluate_block(layout: Layout, st: State, b: int, jac: bool = True) -> BlockEval:
    """Residuals (and Jacobians) of block ``b`` at state ``st``."""
    blk = layout.problem.blocks[b]
    bi = layout.blocks[b]
    cam = blk.camera
    model = layout.models[cam]
    frame = np.asarray(blk.frame, dtype=np.int64)
    m = len(frame)
    X, uv_obs, inv_s = bi.X, bi.uv, bi.inv_s
    Rs: list[np.ndarray] = []
    ts: list[np.ndarray] = []
    for link in blk.chain:
        if link.kind == "seq":
            T = st.seqT[blk.seq][frame]
            Rs.append(T[:, :3, :3])
            ts.append(T[:, :3, 3])
        else:
            T = st.T[link.index]
            Rs.append(T[:3, :3])
            ts.append(T[:3, 3])
    n = len(blk.chain)
    p_in: list[np.ndarray] = [X] * n
    p = X
    for i in range(n - 1, -1, -1):
        p_in[i] = p
        R, t = Rs[i], ts[i]
        if blk.chain[i].direct:
            p = _rot(R, p) + t
        else:
            p = _rot(np.swapaxes(R, -1, -2), p - t)
    Xc = p
    values = st.values[cam]
    if not jac:
        uv, valid = model.project(values, Xc)
        valid = valid & bi.used
        r = (uv_obs - uv) * inv_s[:, None]
        r[~valid] = 0.0
        return BlockEval(r, valid, None, None)
    uv, valid, JX, Jp = model.project_jacobian(values, Xc)
    valid = valid & bi.used
    r = (uv_obs - uv) * inv_s[:, None]
    r[~valid] = 0.0
    scale = np.where(valid, -inv_s, 0.0)[:, None, None]   # d r = -d uv / sigma
    JXs = JX * scale
    Jg = np.zeros((m, 2, len(bi.gcols)))
    nc = len(bi.cam_cols)
    if nc:
        Jg[:, :, :nc] = Jp[:, :, bi.cam_cols] * scale
    dof = layout.seq_dof[blk.seq]
    Js = np.zeros((m, 2, dof)) if dof else None
    Rpre: np.ndarray = np.eye(3)
    for i, link in enumerate(blk.chain):
        needs = (link.kind == "seq" and dof) or (link.kind == "pose" and bi.link_cols[i] >= 0)
        if needs:
            L = _local_jac(Rs[i], ts[i], p_in[i], link.direct)
            J6 = JXs @ (Rpre @ L)
            if link.kind == "seq":
                assert Js is not None
                Js += J6[:, :, PLANAR_COLUMNS] if dof == 3 else J6
            else:
                o = bi.link_cols[i]
                Jg[:, :, o:o + 6] += J6
        RA = Rs[i] if link.direct else np.swapaxes(Rs[i], -1, -2)
        Rpre = Rpre @ RA
    return BlockEval(r, valid, Jg, Js)


@dataclass
class PriorEval:
    """Prior residuals ``r`` (N,) and their Jacobian ``J`` (N, n_global) (dense, small)."""

    r: np.ndarray
    J: np.ndarray | None


def _finite_sigma(s: np.ndarray | None, n: int) -> np.ndarray:
    if s is None:
        return np.full(n, np.inf)
    s = np.asarray(s, dtype=float).reshape(n)
    return np.where(np.isfinite(s) & (s > 0), s, np.inf)


def evaluate_priors(layout: Layout, st: State, jac: bool = True) -> PriorEval:
    """Whitened prior residuals on free intrinsics and non-constant poses."""
    p = layout.problem
    rs: list[float] = []
    Jrows: list[np.ndarray] = []
    F = layout.n_global
    for c, cam in enumerate(p.cameras):
        if cam.prior_mean is None or cam.prior_sigma is None:
            continue
        sig = _finite_sigma(cam.prior_sigma, len(cam.values))
        mean = np.asarray(cam.prior_mean, dtype=float)
        for k, j in enumerate(layout.cam_free[c]):
            if np.isfinite(sig[j]):
                rs.append((st.values[c][j] - mean[j]) / sig[j])
                if jac:
                    row = np.zeros(F)
                    row[layout.cam_offset[c] + k] = 1.0 / sig[j]
                    Jrows.append(row)
    for i, pose in enumerate(p.poses):
        o = layout.pose_offset[i]
        if o < 0 or pose.prior_T is None:
            continue
        Tp = np.asarray(pose.prior_T, dtype=float)
        T = st.T[i]
        sm = _finite_sigma(pose.prior_sigma_m, 3)
        sr = _finite_sigma(pose.prior_sigma_rad, 3)
        dt = T[:3, 3] - Tp[:3, 3]
        for k in range(3):
            if np.isfinite(sm[k]):
                rs.append(dt[k] / sm[k])
                if jac:
                    row = np.zeros(F)
                    row[o + k] = 1.0 / sm[k]
                    Jrows.append(row)
        if np.any(np.isfinite(sr)):
            phi = matrix_to_rotvec(Tp[:3, :3].T @ T[:3, :3])
            Jr = jr_inv(phi) @ T[:3, :3].T if jac else None
            for k in range(3):
                if np.isfinite(sr[k]):
                    rs.append(phi[k] / sr[k])
                    if jac:
                        assert Jr is not None
                        row = np.zeros(F)
                        row[o + 3:o + 6] = Jr[k] / sr[k]
                        Jrows.append(row)
    r = np.array(rs, dtype=float)
    J = (np.array(Jrows, dtype=float).reshape(len(rs), F)) if jac else None
    return PriorEval(r, J)


def residual_vector(layout: Layout, st: State, weights: list[np.ndarray] | None = None
                    ) -> np.ndarray:
    """All whitened residuals as one vector (blocks' points then priors): the function handed to
    :func:`scipy.optimize.least_squares` in the benchmark. ``weights`` (per block (M,)) multiply
    each point's 2 residuals by sqrt(weight) when given."""
    parts: list[np.ndarray] = []
    for b in range(len(layout.problem.blocks)):
        e = evaluate_block(layout, st, b, jac=False)
        r = e.r
        if weights is not None:
            r = r * np.sqrt(weights[b])[:, None]
        parts.append(r.ravel())
    parts.append(evaluate_priors(layout, st, jac=False).r)
    return np.concatenate(parts) if parts else np.zeros(0)
