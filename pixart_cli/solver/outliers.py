"""Outlier rejection by studentized residuals (docs/solver.md).

A fitted residual is smaller than the noise that made it: the parameters it pulls on absorb part
of it. For point i (2 whitened coordinates) the hat block ``h_i = J_i H^+ J_i^T`` (2x2, ``H`` the
normal matrix with the board poses, ``J_i`` its rows of the Jacobian) is that fraction, and the
residual's covariance is ``sigma^2 (I - h_i)``. With 4-point boards each 6-DoF board pose takes
most of its views' noise (``h_i`` ~ 0.75 for a press seen by one camera), so a threshold on the
raw residual norm in units of its median flags good points at ~3 true sigmas.

Each point is judged instead by its studentized norm ``t_i = sqrt(r_i^T (I - w_i h_i)^-1 r_i)``
(``w_i`` the IRLS weight of the point in the fit, 1 for the linear loss); a point left out of the fit (an outlier of the
last round) by its prediction norm ``sqrt(r_i^T (I + h_i)^-1 r_i)``, since its residual also
carries the uncertainty of the prediction. Under Gaussian noise of the stated sigmas both are the
norm of a 2-D standard normal vector. The scale is robust, the median ``t`` of the fitted points
over the Rayleigh median (1 for correct sigmas); a point is an outlier when ``t > K * scale``
(K = ``SolveOptions.outlier_sigma``): a 2-D tail of ``exp(-K^2/2)``, 4e-6 per point at K = 5.
Directions in which a point has no redundancy (an eigenvalue of ``I - h`` below 1 %: a frame
with as many residuals as unknowns) cannot be judged and are left out of the norm (which is then
a 1-D normal's, a smaller tail); a point without any is never flagged.

The hat blocks come from the arrow form of ``H`` without forming its inverse: with
``S = Hgg - E Hbb^-1 E^T`` (``E = Hgb``), ``Z_i = Jb_i Hbb_k^-1`` and, per view v = (block, frame
k), ``P_v = (S^+ E_k)[cols of v]``, ``C_k = E_k^T S^+ E_k``:

    h_i = Z_i Jb_i^T + Jg_i S^+_bb Jg_i^T - (X_i + X_i^T) + Z_i C_k Z_i^T,  X_i = Jg_i P_v Z_i^T

all evaluated over stacked views and pairs of views, as the Schur step (:mod:`normal`).
"""

from __future__ import annotations

import logging

import numpy as np

from pixart_cli.solver.evaluation import Evaluation, point_weights
from pixart_cli.solver.layout import Layout
from pixart_cli.solver.normal import assemble
from pixart_cli.solver.problem import Problem

log = logging.getLogger(__name__)

# median of the norm of a 2-D standard normal vector (Rayleigh): sqrt(2 ln 2)
RAYLEIGH_MEDIAN = float(np.sqrt(2.0 * np.log(2.0)))
# floor of the robust scale (whitened units), so noise-free data does not flag round-off
MIN_OUTLIER_SCALE = 1e-3
# a direction of a point's residual that keeps less than this fraction of its variance (an
# eigenvalue of I - h) is not judged: the fit determines it, and what is left there is round-off
# and unconverged steps magnified by 1/sqrt of it
MIN_REDUNDANCY = 1e-2
# eigenvalue ratio below which a direction of the (normalised) reduced matrix is left out of S^+
PINV_RATIO = 1e-12


def _reduced_pinv(S: np.ndarray) -> np.ndarray:
    """Pseudo-inverse of the symmetric reduced matrix in correlation-scaled coordinates, dropping
    directions with eigenvalue ratio below ``PINV_RATIO`` (the gauge and unobservable ones: they
    do not move any residual, so they carry no leverage)."""
    F = len(S)
    if not F:
        return np.zeros((0, 0))
    d = np.diag(S).copy()
    ok = d > max(float(np.max(d)), 1e-300) * 1e-30
    out = np.zeros((F, F))
    idx = np.flatnonzero(ok)
    if not len(idx):
        return out
    s = np.sqrt(d[idx])
    Sn = S[np.ix_(idx, idx)] / np.outer(s, s)
    w, V = np.linalg.eigh(0.5 * (Sn + Sn.T))
    keep = w > PINV_RATIO * max(float(w[-1]), 1e-300)
    Vk = V[:, keep]
    out[np.ix_(idx, idx)] = (Vk / w[keep]) @ Vk.T / np.outer(s, s)
    return out


def hat_blocks(layout: Layout, ev: Evaluation, active: list[np.ndarray]) -> list[np.ndarray]:
    """Per block (M, 2, 2) the hat blocks ``h_i = J_i H^+ J_i^T`` of every point (whitened), ``H``
    the IRLS-weighted normal matrix of the ``active`` points at ``ev``; see the module docstring.
    Zero for invalid points."""
    p = layout.problem
    w = point_weights(p, ev, active)
    ne = assemble(layout, ev.blocks, w, ev.prior, ev.groups)
    S, _, invs = ne.schur(0.0, None, pinv_blocks=True)
    F = layout.n_global
    Sp = np.zeros((F + 1, F + 1))                     # padded with the dummy column (zero)
    Sp[:F, :F] = _reduced_pinv(0.5 * (S + S.T))
    # per view: P_v = sum over views v' of its frame of S+[cols v, cols v'] W_v' (G x d), and per
    # frame C_k = sum_v W_v^T P_v (d x d)
    P: list[np.ndarray | None] = []
    C: list[np.ndarray | None] = []
    for vw, Wv in zip(layout.views, ne.Wv, strict=True):
        if vw is None or Wv is None or not len(vw.frame):
            P.append(None)
            C.append(None)
            continue
        g = vw.gpad
        Pv = np.matmul(Sp[g[:, :, None], g[:, None, :]], Wv)                     # self pairs
        if len(vw.pa):
            va, vb = vw.pa, vw.pb
            Sab = Sp[g[va][:, :, None], g[vb][:, None, :]]                        # (P, G, G)
            np.add.at(Pv, va, np.matmul(Sab, Wv[vb]))
            np.add.at(Pv, vb, np.matmul(Sab.transpose(0, 2, 1), Wv[va]))
        d = Wv.shape[2]
        Cv = np.matmul(Wv.transpose(0, 2, 1), Pv).reshape(len(Wv), d * d)
        P.append(Pv)
        C.append((vw.to_frame @ Cv).reshape(-1, d, d))
    out: list[np.ndarray] = []
    for b, (e, bi) in enumerate(zip(ev.blocks, layout.blocks, strict=True)):
        assert e.Jg is not None
        s = p.blocks[b].seq
        nb = len(bi.gcols)
        Sbb = Sp[np.ix_(bi.gcols, bi.gcols)]
        h = (np.matmul(e.Jg @ Sbb, e.Jg.transpose(0, 2, 1)) if nb
             else np.zeros((len(e.r), 2, 2)))
        Binv = invs[s]
        if e.Js is not None and Binv is not None:
            k = np.where(bi.bidx >= 0, bi.bidx, 0)
            Z = np.matmul(e.Js, Binv[k])                                          # (M, 2, d)
            h = h + np.matmul(Z, e.Js.transpose(0, 2, 1))
            vw, Pv, Ck = layout.views[s], P[s], C[s]
            if nb and vw is not None and Pv is not None and Ck is not None:
                pos = vw.offset[b] + np.searchsorted(bi.kidx, k)
                pos = np.minimum(pos, len(Pv) - 1)
                X = np.matmul(np.matmul(e.Jg, Pv[pos][:, :nb, :]), Z.transpose(0, 2, 1))
                h = h - X - X.transpose(0, 2, 1) + np.matmul(np.matmul(Z, Ck[k]), Z.transpose(0, 2, 1))
            h = np.where((bi.bidx >= 0)[:, None, None], h, 0.0)
        out.append(np.where(e.valid[:, None, None], h, 0.0))
    return out


def studentized_norms(layout: Layout, ev: Evaluation, active: list[np.ndarray]
                      ) -> list[np.ndarray]:
    """Per block (M,) studentized residual norm of every point (whitened units; NaN where the
    point is invalid or has no redundancy); see the module docstring."""
    p = layout.problem
    w = point_weights(p, ev, active)
    out = []
    I2 = np.eye(2)
    for e, h, a, wb in zip(ev.blocks, hat_blocks(layout, ev, active), active, w, strict=True):
        inside = e.valid & a
        wi = np.where(inside, wb, 1.0)[:, None, None]
        # the residual of a fitted point keeps I - w h of its noise (a point the robust loss
        # down-weights barely pulls the fit: its residual is nearly a prediction error), a
        # left-out one has I + h
        V = np.where(inside[:, None, None], I2 - wi * h, I2 + h)                  # (M, 2, 2)
        lam, U = np.linalg.eigh(0.5 * (V + np.swapaxes(V, 1, 2)))
        # directions the fit determines (the residual keeps < MIN_REDUNDANCY of its variance)
        # cannot be judged: they are left out of the norm
        keep = lam > MIN_REDUNDANCY
        proj = np.einsum("mik,mi->mk", U, e.r)                                    # (M, 2)
        q = np.sum(np.where(keep, proj**2 / np.where(keep, lam, 1.0), 0.0), axis=1)
        ok = e.valid & keep.any(axis=1)
        out.append(np.where(ok, np.sqrt(q), np.nan))
    return out


def robust_scale(norms: list[np.ndarray], fitted: list[np.ndarray]) -> float:
    """Median studentized norm of the ``fitted`` points over the Rayleigh median (1 for correct
    sigmas), floored at ``MIN_OUTLIER_SCALE``; 1 when no point can be judged."""
    pool = np.concatenate([n[f & np.isfinite(n)] for n, f in zip(norms, fitted, strict=True)]
                          or [np.zeros(0)])
    if not len(pool):
        return 1.0
    return max(float(np.median(pool)) / RAYLEIGH_MEDIAN, MIN_OUTLIER_SCALE)


def find_outliers(layout: Layout, ev: Evaluation, used: list[np.ndarray],
                  active: list[np.ndarray], nsigma: float) -> list[np.ndarray]:
    """Points (per block (M,) bool, among ``used``) whose studentized norm exceeds ``nsigma``
    robust scales at the fit ``ev`` of the ``active`` points; see the module docstring."""
    norms = studentized_norms(layout, ev, active)
    scale = robust_scale(norms, [a & e.valid for a, e in zip(active, ev.blocks, strict=True)])
    log.debug("outlier scale %.4g (whitened), threshold %.3g", scale, nsigma * scale)
    stuck = _undetermined(layout, ev, used, active)
    return [u & e.valid & ((np.isfinite(n) & (np.nan_to_num(n) > nsigma * scale)) | x)
            for n, e, u, x in zip(norms, ev.blocks, used, stuck, strict=True)]


def _undetermined(layout: Layout, ev: Evaluation, used: list[np.ndarray],
                  active: list[np.ndarray]) -> list[np.ndarray]:
    """Per block (M,) the rejected points (used, not active) on board frames that the active
    points do not determine (at most dof residuals): the pose there is what an earlier fit left,
    so their residuals say nothing, and they stay rejected rather than come back and go again."""
    p = layout.problem
    kept = [np.zeros(n, dtype=np.int64) for n in layout.seq_nfree]
    for j, (bi, a, e) in enumerate(zip(layout.blocks, active, ev.blocks, strict=True)):
        s = p.blocks[j].seq
        if layout.seq_dof[s]:
            m = a & e.valid & (bi.bidx >= 0)
            np.add.at(kept[s], bi.bidx[m], 1)
    out = []
    for j, (bi, u, a) in enumerate(zip(layout.blocks, used, active, strict=True)):
        s = p.blocks[j].seq
        dof = layout.seq_dof[s]
        if not dof:
            out.append(np.zeros(len(u), dtype=bool))
            continue
        idx = np.where(bi.bidx >= 0, bi.bidx, 0)
        out.append(u & ~a & (bi.bidx >= 0) & (2 * kept[s][idx] <= dof))
    return out


def per_camera(problem: Problem, outlier: list[np.ndarray]) -> dict[str, int]:
    """Number of points flagged per camera name (every camera listed, 0 when none)."""
    out = {c.name: 0 for c in problem.cameras}
    for blk, o in zip(problem.blocks, outlier, strict=True):
        out[problem.cameras[blk.camera].name] += int(np.sum(o))
    return out
