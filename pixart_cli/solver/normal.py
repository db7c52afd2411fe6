"""Normal equations in arrow form and their solution by the Schur complement on board frames.

With global parameters g (intrinsics, camera poses; dense, F of them) and board frames b (one small
d x d block per frame, d = 6 or 3; no coupling between frames), the Gauss-Newton normal equations

    [ Hgg  Hgb ] [hg]     [gg]
    [ Hbg  Hbb ] [hb] = - [gb]

are solved by eliminating hb: ``S = Hgg - Hgb Hbb^-1 Hbg`` (the reduced camera system),
``S hg = -(gg - Hgb Hbb^-1 gb)``, then ``hb = -Hbb^-1 (gb + Hbg hg)`` frame by frame. ``Hbb^-1`` is
a stack of (K,d,d) inverses. ``Hgb`` is sparse (a frame couples only to the cameras that see it)
and is kept per observation block, ``W_b`` (K_b, nb, d); the Schur product is accumulated over the
pairs of blocks that share frames, ``sum_k W_a[k] Hbb_k^-1 W_b[k]^T`` (one tensordot per pair).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from pixart_cli.solver.layout import Layout
from pixart_cli.solver.residuals import BlockEval, PriorEval

log = logging.getLogger(__name__)


@dataclass
class SeqNormal:
    """Board part of one non-constant sequence: ``Hbb`` (K,d,d), ``gb`` (K,d)."""

    Hbb: np.ndarray
    gb: np.ndarray


@dataclass
class NormalEquations:
    """``H = J^T W J`` and ``g = J^T W r`` in arrow form; ``seq[s]`` is None for constant
    sequences. The coupling ``Hgb`` is kept per observation block: ``W[b]`` (K_b, nb, d) over the
    block's global columns ``layout.blocks[b].gcols`` and its frames ``layout.blocks[b].kidx``
    (None for blocks on a constant sequence)."""

    layout: Layout
    Hgg: np.ndarray
    gg: np.ndarray
    seq: list[SeqNormal | None]
    W: list[np.ndarray | None]

    @property
    def n_global(self) -> int:
        return len(self.gg)

    def gradient_parts(self) -> list[np.ndarray]:
        return [self.gg] + [s.gb.ravel() for s in self.seq if s is not None]

    def diag_parts(self) -> list[np.ndarray]:
        return [np.diag(self.Hgg).copy()] + [
            np.einsum("kii->ki", s.Hbb).ravel() for s in self.seq if s is not None]

    def _blocks(self) -> list[tuple[int, np.ndarray, np.ndarray, int]]:
        """(block, gcols, kidx, seq) of the blocks with a coupling matrix."""
        L = self.layout
        return [(b, L.blocks[b].gcols, L.blocks[b].kidx, L.problem.blocks[b].seq)
                for b in range(len(self.W)) if self.W[b] is not None]

    def schur(self, lam: float = 0.0, frozen: np.ndarray | None = None,
              pinv_blocks: bool = False) -> tuple[np.ndarray, np.ndarray, list[np.ndarray | None]]:
        """Reduced matrix ``S`` (F,F), reduced right-hand side ``-(gg - Hgb Hbb^-1 gb)`` (F,) and
        the per-sequence (damped) inverses of ``Hbb``. With ``lam`` > 0 both blocks are damped by
        ``lam * max(diag, floor)`` (Marquardt). ``frozen`` (F,) bool global parameters get
        ``h = 0`` (identity rows). ``pinv_blocks`` uses guarded pseudo-inverses of the board
        blocks (for the covariance) instead of inverses."""
        F = self.n_global
        S = self.Hgg.copy()
        rhs = -self.gg.copy()
        if lam > 0:
            d = np.diag(self.Hgg)
            S[np.diag_indices(F)] += lam * np.maximum(d, _floor(d))
        invs: list[np.ndarray | None] = []
        for sq in self.seq:
            if sq is None:
                invs.append(None)
                continue
            B = sq.Hbb
            if lam > 0:
                B = B.copy()
                db = np.einsum("kii->ki", B)
                db += lam * np.maximum(db, _floor(db))
            invs.append(_block_pinv(B) if pinv_blocks else _block_inv(B))
        Y: dict[int, np.ndarray] = {}
        for b, gcols, kidx, s in self._blocks():
            Binv = invs[s]
            sq = self.seq[s]
            assert Binv is not None and sq is not None
            Wb = self.W[b]
            assert Wb is not None
            Yb = np.matmul(Wb, Binv[kidx])                                 # (K_b, nb, d)
            Y[b] = Yb
            rhs[gcols] += (Yb @ sq.gb[kidx][:, :, None]).sum(axis=0)[:, 0]
        for a, b, ia, ib in self.layout.pairs:
            Wb = self.W[b]
            assert Wb is not None
            P = np.tensordot(Y[a][ia], Wb[ib], axes=([0, 2], [0, 2]))       # (nb_a, nb_b)
            ga = self.layout.blocks[a].gcols
            gb_ = self.layout.blocks[b].gcols
            S[np.ix_(ga, gb_)] -= P
            if a != b:
                S[np.ix_(gb_, ga)] -= P.T
        if frozen is not None and frozen.any():
            S[frozen, :] = 0.0
            S[:, frozen] = 0.0
            S[frozen, frozen] = 1.0
            rhs[frozen] = 0.0
        return S, rhs, invs

    def solve(self, lam: float, frozen: np.ndarray | None = None
              ) -> tuple[np.ndarray, list[np.ndarray | None], float]:
        """Damped step: ``hg`` (F,), per sequence ``hb`` (K,d) (None if constant) and the
        predicted cost reduction of the linear model."""
        S, rhs, invs = self.schur(lam, frozen)
        hg = _spd_solve(S, rhs)
        rbs: list[np.ndarray | None] = [None if sq is None else -sq.gb.copy() for sq in self.seq]
        for b, gcols, kidx, s in self._blocks():
            rb = rbs[s]
            Wb = self.W[b]
            assert rb is not None and Wb is not None
            rb[kidx] -= Wb.transpose(0, 2, 1) @ hg[gcols]
        dg = np.diag(self.Hgg)
        Dg = np.maximum(dg, _floor(dg))
        pred = 0.5 * float(lam * hg @ (Dg * hg) - self.gg @ hg)
        hbs: list[np.ndarray | None] = []
        for sq, Binv, rb in zip(self.seq, invs, rbs, strict=True):
            if sq is None or Binv is None or rb is None:
                hbs.append(None)
                continue
            hb = (Binv @ rb[:, :, None])[:, :, 0]
            db = np.einsum("kii->ki", sq.Hbb)
            Db = np.maximum(db, _floor(db))
            pred += 0.5 * float(lam * np.sum(hb * Db * hb) - np.sum(sq.gb * hb))
            hbs.append(hb)
        return hg, hbs, pred

    def to_dense(self) -> tuple[np.ndarray, np.ndarray]:
        """The full (F+B, F+B) matrix and (F+B,) gradient, board frames in order (for tests)."""
        F = self.n_global
        offs = []
        o = F
        for sq in self.seq:
            offs.append(o)
            if sq is not None:
                o += sq.gb.size
        H = np.zeros((o, o))
        g = np.zeros(o)
        H[:F, :F] = self.Hgg
        g[:F] = self.gg
        for s, sq in enumerate(self.seq):
            if sq is None:
                continue
            K, d = sq.gb.shape
            for k in range(K):
                i = offs[s] + k * d
                H[i:i + d, i:i + d] = sq.Hbb[k]
            g[offs[s]:offs[s] + K * d] = sq.gb.ravel()
        for b, gcols, kidx, s in self._blocks():
            Wb = self.W[b]
            assert Wb is not None
            d = Wb.shape[2]
            for j, k in enumerate(kidx):
                i = offs[s] + int(k) * d
                H[np.ix_(gcols, np.arange(i, i + d))] += Wb[j]
                H[np.ix_(np.arange(i, i + d), gcols)] += Wb[j].T
        return H, g

    def dense_damping(self) -> np.ndarray:
        """The Marquardt damping diagonal (F+B,) used by :meth:`solve` (for tests)."""
        d = np.diag(self.Hgg)
        parts = [np.maximum(d, _floor(d))]
        for sq in self.seq:
            if sq is not None:
                db = np.einsum("kii->ki", sq.Hbb)
                parts.append(np.maximum(db, _floor(db)).ravel())
        return np.concatenate(parts)


def _floor(d: np.ndarray) -> float:
    """Smallest damping weight: keeps the damped matrix definite for zero-information entries."""
    m = float(np.max(d)) if d.size else 0.0
    return max(1e-12 * m, 1e-300)


def _block_inv(B: np.ndarray) -> np.ndarray:
    """Stack of inverses (K,d,d); falls back to guarded pseudo-inverses for singular blocks."""
    if not len(B):
        return B.copy()
    try:
        return np.linalg.inv(B)
    except np.linalg.LinAlgError:
        return _block_pinv(B)


def _block_pinv(B: np.ndarray, rcond: float = 1e-12) -> np.ndarray:
    """Stack of symmetric pseudo-inverses (K,d,d) dropping eigenvalues below rcond * largest."""
    if not len(B):
        return B.copy()
    w, V = np.linalg.eigh(B)
    wmax = np.max(np.abs(w), axis=1, keepdims=True)
    keep = w > rcond * wmax
    winv = np.where(keep, 1.0 / np.where(keep, w, 1.0), 0.0)
    return np.einsum("kij,kj,klj->kil", V, winv, V)


def _spd_solve(S: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve the symmetric system by Cholesky; least squares when it is not positive definite."""
    if not len(rhs):
        return rhs.copy()
    try:
        c = scipy.linalg.cho_factor(S, lower=True, check_finite=False)
        out: np.ndarray = scipy.linalg.cho_solve(c, rhs, check_finite=False)
        return out
    except (np.linalg.LinAlgError, ValueError):
        sol = np.linalg.lstsq(S, rhs, rcond=1e-14)[0]
        return np.asarray(sol)


def assemble(layout: Layout, evals: list[BlockEval], weights: list[np.ndarray],
             prior: PriorEval) -> NormalEquations:
    """Normal equations of the weighted whitened residuals (weights (M,) per block, per point)."""
    F = layout.n_global
    Hgg = np.zeros((F, F))
    gg = np.zeros(F)
    seq: list[SeqNormal | None] = []
    for s, dof in enumerate(layout.seq_dof):
        if dof:
            K = layout.seq_nfree[s]
            seq.append(SeqNormal(np.zeros((K, dof, dof)), np.zeros((K, dof))))
        else:
            seq.append(None)
    W: list[np.ndarray | None] = []
    for b, (e, w) in enumerate(zip(evals, weights, strict=True)):
        bi = layout.blocks[b]
        blk = layout.problem.blocks[b]
        assert e.Jg is not None
        ww = np.where(e.valid, w, 0.0)
        nb = len(bi.gcols)
        wr = e.r * ww[:, None]                      # (M,2)
        Jgw = e.Jg * ww[:, None, None]
        if nb:
            A = e.Jg.reshape(-1, nb)
            Aw = Jgw.reshape(-1, nb)
            Hgg[np.ix_(bi.gcols, bi.gcols)] += Aw.T @ A
            gg[bi.gcols] += Aw.T @ e.r.ravel()
        sq = seq[blk.seq]
        if sq is None or e.Js is None or bi.agg is None:
            W.append(None)
            continue
        d = e.Js.shape[2]
        m = len(ww)
        JsT = e.Js.transpose(0, 2, 1)                                  # (M,d,2)
        hbb = ((JsT * ww[:, None, None]) @ e.Js).reshape(m, d * d)
        sq.Hbb[bi.kidx] += (bi.agg @ hbb).reshape(-1, d, d)
        sq.gb[bi.kidx] += bi.agg @ (JsT @ wr[:, :, None])[:, :, 0]
        if nb:
            hgb = (Jgw.transpose(0, 2, 1) @ e.Js).reshape(m, nb * d)
            W.append((bi.agg @ hgb).reshape(-1, nb, d))
        else:
            W.append(None)
    if prior.J is not None and len(prior.r):
        Hgg += prior.J.T @ prior.J
        gg += prior.J.T @ prior.r
    return NormalEquations(layout, Hgg, gg, seq, W)
