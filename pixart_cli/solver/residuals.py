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
from pixart_cli.solver.groups import BlockGroup
from pixart_cli.solver.layout import PLANAR_COLUMNS, Layout, State

log = logging.getLogger(__name__)


@dataclass
class BlockEval:
    """Evaluation of one block: ``r`` (M,2) whitened residual (0 where invalid or unused),
    ``valid`` (M,) projectable, ``Jg`` (M,2,len(gcols)) d r / d global, ``Js`` (M,2,dof)
    d r / d board frame (None when the sequence is constant or jac=False). A group's evaluation
    keeps both and the residuals in one array ``Jc`` (``Js = Jc[:, :, :dof]``,
    ``Jg = Jc[:, :, dof:dof + G]``, ``r`` copied into ``Jc[:, :, -1]``), which the normal
    equations' products use as it is."""

    r: np.ndarray
    valid: np.ndarray
    Jg: np.ndarray | None
    Js: np.ndarray | None
    Jc: np.ndarray | None = None   # [Js | Jg | r] (M, 2, dof + G + 1): Js, Jg are views of it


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


def evaluate_blocks(layout: Layout, st: State, jac: bool = True
                    ) -> tuple[list[BlockEval], list[BlockEval]]:
    """:func:`evaluate_block` of every block, computed group by group (``layout.groups``: blocks
    of one chain shape) on stacked arrays: the chain, its Jacobians and the residuals are formed
    for all observations of a group at once; only the projection runs per block, since a camera
    model takes one parameter vector. Returns the per-block evaluations (views into the group
    arrays) and the per-group ones (``Jg`` (N, 2, G) padded to the group's widest block)."""
    out: list[BlockEval | None] = [None] * len(layout.problem.blocks)
    groups = []
    for g in layout.groups:
        ge, per_block = _evaluate_group(layout, st, g, jac)
        groups.append(ge)
        for b, e in zip(g.blocks, per_block, strict=True):
            out[b] = e
    return [e for e in out if e is not None], groups


def _evaluate_group(layout: Layout, st: State, g: BlockGroup, jac: bool
                    ) -> tuple[BlockEval, list[BlockEval]]:
    """One group's residuals (and Jacobians) on stacked arrays. The chain and the link Jacobians
    are formed component-wise (structure of arrays: points along the last, contiguous axis, e.g.
    ``p`` (3, N), rotations (3, 3, N), ``d r / d X`` (2, 3, N)), so that every numpy call works on
    contiguous rows of N numbers; the (N, 3) x (3, 3) stacks of the array-of-structures layout
    have strides of 24-72 bytes and cost 3-5x more per element on the solver's sizes. The 3x3
    products over the stack are einsums (2-3x the written-out sums of broadcast rows)."""
    N = len(g.frame)
    Rs: list[np.ndarray] = []
    ts: list[np.ndarray] = []
    if st.T:
        Tposes = np.array(st.T)
        Rp = np.ascontiguousarray(Tposes[:, :3, :3].transpose(1, 2, 0))           # (3, 3, P)
        tp = np.ascontiguousarray(Tposes[:, :3, 3].T)                              # (3, P)
    for (kind, _), pidx in zip(g.chain, g.pose_index, strict=True):
        if kind == "seq":
            Tk = st.seqT[g.seq]
            R = np.ascontiguousarray(Tk[:, :3, :3].transpose(1, 2, 0))            # (3, 3, K)
            t = np.ascontiguousarray(Tk[:, :3, 3].T)
            idx = g.frame
        else:
            assert pidx is not None
            R, t, idx = Rp, tp, pidx
        # np.take: C-contiguous rows (fancy indexing on the last axis is strided)
        Rs.append(np.take(R.reshape(9, -1), idx, axis=1).reshape(3, 3, -1))        # (3, 3, N)
        ts.append(np.take(t, idx, axis=1))                                         # (3, N)
    n = len(g.chain)
    # forward through the chain, keeping per link the vector its Jacobian crosses with:
    # R p (direct link) or p - t (inverse link)
    p = _points_soa(g)
    lever: list[np.ndarray] = [p] * n
    for i in range(n - 1, -1, -1):
        R = Rs[i]
        if g.chain[i][1]:
            lever[i] = np.einsum("jkn,kn->jn", R, p)                              # R p
            p = lever[i] + ts[i]
        else:
            lever[i] = p - ts[i]
            p = np.einsum("kjn,kn->jn", R, lever[i])                              # R^T (p - t)
    Xc = p.T                                                 # (N, 3), rows of p contiguous
    assert g.runs is not None
    Jg = None
    if not jac:
        uv = np.empty((N, 2))
        valid = np.empty(N, dtype=bool)
        for lo, hi, i in g.runs:                  # one projection per camera (run of blocks)
            cam = layout.problem.blocks[g.blocks[i]].camera
            uv[lo:hi], valid[lo:hi] = layout.models[cam].project(st.values[cam], Xc[lo:hi])
    else:
        Jc = np.zeros((N, 2, g.dof + g.G + 1))
        Jg = Jc[:, :, g.dof:g.dof + g.G]
        uv, valid, JX, fills = _project_group(layout, st, g, Xc)
    valid &= g.used
    r = (g.uv - uv) * g.inv_s[:, None]
    r[~valid] = 0.0
    Js = None
    if jac:
        assert Jg is not None
        Jc[:, :, -1] = r
        sc = np.where(valid, -g.inv_s, 0.0)                    # d r = -d uv / sigma
        written: list[tuple[int, int]] = []                   # Jg columns written so far
        for rows, Jp, cc in fills:                            # intrinsics: d uv / d values
            Jr = Jp.transpose(1, 2, 0)[:, _columns(cc)]           # (2, c, n): rows when the model
            Jg[rows, :, :len(cc)] = np.multiply(Jr, sc[rows]).transpose(2, 0, 1)   # built them so
            written.append((0, len(cc)))
        seq_written = False
        # d r / d (output of link i), (2, 3, N); order="C": a ufunc keeps its input's (N, 2, 3)
        # memory order otherwise, and every product below would run on strided rows
        A = np.multiply(JX.transpose(1, 2, 0), sc, order="C")
        dof = g.dof
        for i, (kind, direct) in enumerate(g.chain):
            needs = _link_needed(g, i)
            last = i + 1 == n
            R = Rs[i]
            # d r / d (dt, dr) of link i: [A, (R p) x A] (direct) or [-B, B x (p - t)] with
            # B = A R^T (inverse; B is also d r / d (output of link i + 1))
            if direct:
                J6 = _link_jac6(A, lever[i], True) if needs else None
                if not last:                                   # A R
                    A = np.einsum("rkn,kjn->rjn", A, R)
            else:                                              # A R^T
                A = np.einsum("rkn,jkn->rjn", A, R)
                J6 = _link_jac6(A, lever[i], False) if needs else None
            if J6 is None:
                continue
            J6 = J6.transpose(2, 0, 1)                         # (N, 2, 6) view
            if kind == "seq":
                Js = Jc[:, :, :dof]
                Jl = J6[:, :, PLANAR_COLUMNS] if dof == 3 else J6
                if seq_written:
                    Js += Jl
                else:                               # still zero: assign (the same numbers)
                    Js[...] = Jl
                seq_written = True
            else:
                _add_link_columns(Jg, J6, g, i, written)
        if dof:
            Js = Jc[:, :, :dof]
    out = []
    for i, b in enumerate(g.blocks):
        sl = slice(int(g.start[i]), int(g.start[i + 1]))
        nb = len(layout.blocks[b].gcols)
        out.append(BlockEval(r[sl], valid[sl], None if Jg is None else Jg[sl, :, :nb],
                             None if Js is None else Js[sl]))
    return BlockEval(r, valid, Jg, Js, Jc if jac else None), out


def _link_needed(g: BlockGroup, i: int) -> bool:
    """Whether chain link i of the group has free parameters (a free sequence, or a pose free for
    some observation), formed once per group."""
    needs = g.__dict__.get("_needs")
    if needs is None:
        needs = [bool(g.dof) if kind == "seq" else bool(np.any(cols >= 0))
                 for (kind, _), cols in zip(g.chain, g.link_col, strict=True)]
        g.__dict__["_needs"] = needs
    out: bool = needs[i]
    return out


def _points_soa(g: BlockGroup) -> np.ndarray:
    """The group's board points as (3, N) rows, formed once per group."""
    cache = g.__dict__.get("_x_soa")
    if cache is None or cache[0] is not g.X:
        cache = (g.X, np.ascontiguousarray(np.asarray(g.X, dtype=float).T))
        g.__dict__["_x_soa"] = cache
    out: np.ndarray = cache[1]
    return out


def _link_jac6(B: np.ndarray, v: np.ndarray, direct: bool) -> np.ndarray:
    """(2, 6, N) ``[B, -(B x v)]`` (direct link, ``B`` = A, ``v`` = R p) or ``[-B, B x v]``
    (inverse link, ``B`` = A R^T, ``v`` = p - t), rows of ``B`` (2, 3, N) crossed with ``v``
    (3, N), component-wise."""
    J = np.empty((2, 6, B.shape[2]))
    b0, b1, b2 = B[:, 0], B[:, 1], B[:, 2]
    v0, v1, v2 = v
    if direct:
        J[:, :3] = B
        np.subtract(b2 * v1, b1 * v2, out=J[:, 3])
        np.subtract(b0 * v2, b2 * v0, out=J[:, 4])
        np.subtract(b1 * v0, b0 * v1, out=J[:, 5])
    else:
        np.negative(B, out=J[:, :3])
        np.subtract(b1 * v2, b2 * v1, out=J[:, 3])
        np.subtract(b2 * v0, b0 * v2, out=J[:, 4])
        np.subtract(b0 * v1, b1 * v0, out=J[:, 5])
    return J


def _add_link_columns(Jg: np.ndarray, J6: np.ndarray, g: BlockGroup, i: int,
                      written: list[tuple[int, int]]) -> None:
    """Add link i's (N, 2, 6) Jacobian into the group's columns: in one operation when every
    observation with the link's pose free has it at the same offset and the others have only
    padding there (``BlockGroup.link_fast``), else run by run. Columns no earlier link wrote
    (``written``: their ranges, extended here; still zero) are assigned rather than added to:
    the same numbers, without numpy's slow in-place loop over a strided 6-wide slice."""
    fast = g.link_fast[i] if g.link_fast is not None else None
    if fast is not None:
        _put(Jg, np.s_[:, :, fast:fast + 6], J6, fast, written)
        written.append((fast, fast + 6))
        return
    assert g.runs is not None
    cols = g.link_col[i]
    new: list[tuple[int, int]] = []
    for lo, hi, _ in g.runs:
        o = int(cols[lo]) if hi > lo else -1
        if o >= 0:
            _put(Jg, np.s_[lo:hi, :, o:o + 6], J6[lo:hi], o, written)
            new.append((o, o + 6))
    written.extend(new)


def _put(Jg: np.ndarray, where: tuple, J: np.ndarray, o: int,
         written: list[tuple[int, int]]) -> None:
    """``Jg[where] += J``, as an assignment when columns ``o:o + 6`` are still zero."""
    if any(a < o + 6 and o < b for a, b in written):
        Jg[where] += J
    else:
        Jg[where] = J


def _project_group(layout: Layout, st: State, g: BlockGroup, Xc: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                              list[tuple[slice, np.ndarray, np.ndarray]]]:
    """Pixels, validity, d uv / d X_cam (N, 2, 3) and the intrinsic columns to fill: (rows,
    d uv / d values of those rows, the free intrinsics ``cam_cols`` among them) per run, or one
    for all when the runs share them: all runs of one camera model in one stacked evaluation."""
    assert g.runs is not None
    N = len(Xc)
    cams = [layout.problem.blocks[g.blocks[i]].camera for _, _, i in g.runs]
    if g.run_model is not None:
        model = layout.models[cams[0]]
        uv, valid, JX, Jp = model.project_jacobian_runs(
            [st.values[c] for c in cams], [hi - lo for lo, hi, _ in g.runs], Xc)
        cc = g.run_cam_cols
        if cc is not None:
            return uv, valid, JX, ([(slice(0, N), Jp, cc)] if len(cc) else [])
    else:
        uv = np.empty((N, 2))
        valid = np.empty(N, dtype=bool)
        JX = np.empty((N, 2, 3))
        Jp = None
    fills = []
    for (lo, hi, i), cam in zip(g.runs, cams, strict=True):
        b = g.blocks[i]
        cc = layout.blocks[b].cam_cols
        if Jp is None:
            uv[lo:hi], valid[lo:hi], JX[lo:hi], Jpr = layout.models[cam].project_jacobian(
                st.values[cam], Xc[lo:hi])
        else:
            Jpr = Jp[lo:hi]
        if len(cc):
            fills.append((slice(lo, hi), Jpr, cc))
    return uv, valid, JX, fills


def _columns(cc: np.ndarray) -> slice | np.ndarray:
    """``cc`` (ascending column indices) as a slice when it is a range: a basic-index copy of the
    last axis instead of a gather (10x faster on (N, 2, 9) Jacobians)."""
    if len(cc) and int(cc[-1]) - int(cc[0]) + 1 == len(cc) and bool(np.all(np.diff(cc) == 1)):
        return slice(int(cc[0]), int(cc[-1]) + 1)
    return cc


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


def jr_inv_stack(phi: np.ndarray) -> np.ndarray:
    """:func:`jr_inv` of each row of ``phi`` (P, 3) -> (P, 3, 3)."""
    th = np.linalg.norm(phi, axis=1)
    K = skew(phi).reshape(-1, 3, 3)
    small = th < 1e-5
    ths = np.where(small, 1.0, th)
    c = np.where(small, 1.0 / 12.0, 1.0 / ths**2 - (1.0 + np.cos(ths)) / (2.0 * ths * np.sin(ths)))
    return np.eye(3) + 0.5 * K + c[:, None, None] * (K @ K)


def evaluate_priors(layout: Layout, st: State, jac: bool = True) -> PriorEval:
    """Whitened prior residuals on free intrinsics and non-constant poses, in the order: per
    camera its free intrinsics with a finite prior sigma, then per pose its translation then
    rotation components with finite sigmas. Built from ``layout.priors`` (fixed index arrays) with
    one batched rotation-vector and Jacobian evaluation over all poses."""
    pr = layout.priors
    F = layout.n_global
    parts: list[np.ndarray] = []
    Jparts: list[np.ndarray] = []
    if len(pr.cam_cam):
        x = np.array([st.values[c][j] for c, j in zip(pr.cam_cam, pr.cam_param, strict=True)])
        parts.append((x - pr.cam_mean) / pr.cam_sigma)
        if jac:
            Jc = np.zeros((len(x), F))
            Jc[np.arange(len(x)), pr.cam_col] = 1.0 / pr.cam_sigma
            Jparts.append(Jc)
    if len(pr.pose):
        T = np.array([st.T[i] for i in pr.pose])                               # (P, 4, 4)
        R = T[:, :3, :3]
        dt = (T[:, :3, 3] - pr.Tp[:, :3, 3]) / pr.sm                           # inf sigma -> 0
        phi = matrix_to_rotvec(np.swapaxes(pr.Tp[:, :3, :3], 1, 2) @ R)        # (P, 3)
        Jr = jr_inv_stack(phi) @ np.swapaxes(R, 1, 2) if jac else None
        if pr.WR is not None:
            phi = np.einsum("pij,pj->pi", pr.WR, phi)
            Jr = pr.WR @ Jr if Jr is not None else None
        rot = phi / pr.sr
        vals = np.concatenate([dt, rot], axis=1)                               # (P, 6)
        parts.append(vals[pr.pose_keep])
        if jac:
            assert Jr is not None
            Jp = np.zeros((len(pr.pose), 6, F))
            for k in range(3):
                Jp[np.arange(len(pr.pose)), k, pr.pose_col + k] = 1.0 / pr.sm[:, k]
            cols = pr.pose_col[:, None] + 3 + np.arange(3)                     # (P, 3)
            Jp[np.arange(len(pr.pose))[:, None, None], 3 + np.arange(3)[None, :, None],
               cols[:, None, :]] = Jr / pr.sr[:, :, None]
            Jparts.append(Jp[pr.pose_keep])
    r = np.concatenate(parts) if parts else np.zeros(0)
    J: np.ndarray | None = None
    if jac:
        J = np.concatenate(Jparts) if Jparts else np.zeros((0, F))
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
