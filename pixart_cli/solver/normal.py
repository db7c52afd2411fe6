"""Normal equations in arrow form and their solution by the Schur complement on board frames.

With global parameters g (intrinsics, camera poses; dense, F of them) and board frames b (one small
d x d block per frame, d = 6 or 3; no coupling between frames), the Gauss-Newton normal equations

    [ Hgg  Hgb ] [hg]     [gg]
    [ Hbg  Hbb ] [hb] = - [gb]

are solved by eliminating hb: ``S = Hgg - Hgb Hbb^-1 Hbg`` (the reduced camera system),
``S hg = -(gg - Hgb Hbb^-1 gb)``, then ``hb = -Hbb^-1 (gb + Hbg hg)`` for all frames at once.
``Hbb^-1`` is a stack of (K,d,d) inverses. ``Hgb`` is sparse (a frame couples only to the cameras
that see it) and is kept per *view* (one block's observations of one frame), stacked over all
views of a sequence as ``Wv`` (V, G, d) with padded column indices (``layout.views``). The Schur
product ``sum_k W_a[k] Hbb_k^-1 W_b[k]^T`` is formed for every pair of views of the same frame in
one batched matmul and scattered into ``S`` with one ``bincount``; nothing in an iteration loops
over frames, views or observations in Python, and no array grows with frames x frames or
cameras^2 x frames (docs/solver.md).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from pixart_cli.solver.groups import BlockGroup, SeqViews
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
    (None for blocks on a constant sequence), and the same numbers stacked over all views of a
    sequence, ``Wv[s]`` (V, G, d) in the order of ``layout.views[s]`` (zero in the padding)."""

    layout: Layout
    Hgg: np.ndarray
    gg: np.ndarray
    seq: list[SeqNormal | None]
    W: list[np.ndarray | None]
    Wv: list[np.ndarray | None]     # per sequence: the couplings of its views (V, G, d), padded
    last_step_terms: tuple[float, float] = (0.0, 0.0)   # g.h and lam h.D.h of the last :meth:`solve`
    last_global_q: float = 0.0      # h_g S h_g of the last :meth:`solve` (S the damped reduced matrix)

    @property
    def n_global(self) -> int:
        return len(self.gg)

    def WvT(self, s: int) -> np.ndarray | None:
        """``Wv[s]`` transposed per view, (V, d, G), contiguous (a strided operand makes
        ``np.matmul`` several times slower); formed once per assembly."""
        cache = self.__dict__.setdefault("_wvt", {})
        if s not in cache:
            Wv = self.Wv[s]
            cache[s] = None if Wv is None else np.ascontiguousarray(Wv.transpose(0, 2, 1))
        out: np.ndarray | None = cache[s]
        return out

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
        for s, (sq, Binv, Wv) in enumerate(zip(self.seq, invs, self.Wv, strict=True)):
            vw = self.layout.views[s]
            if sq is None or Binv is None or Wv is None or vw is None or not len(vw.frame):
                continue
            WvT = self.WvT(s)
            assert WvT is not None
            YT = np.matmul(Binv[vw.frame], WvT)          # (V, d, G): (W Hbb^-1)^T per view
            yg = np.einsum("vdg,vd->vg", YT, sq.gb[vw.frame])           # (V, G)
            rhs += np.bincount(vw.gpad.ravel(), yg.ravel(), minlength=F + 1)[:F]
            S -= _pair_products(YT, Wv, WvT, vw, F)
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
        self.last_global_q = float(hg @ rhs)         # h S h: the step's length in the reduced metric
        rbs: list[np.ndarray | None] = [None if sq is None else -sq.gb.copy() for sq in self.seq]
        hgp = np.append(hg, 0.0)                                            # dummy column: 0
        for s, (rb, Wv) in enumerate(zip(rbs, self.Wv, strict=True)):
            vw = self.layout.views[s]
            if rb is None or Wv is None or vw is None or not len(vw.frame):
                continue
            WvT = self.WvT(s)                     # (V, d, G): the sum over g runs along rows
            assert WvT is not None
            per_view = np.einsum("vdg,vg->vd", WvT, hgp[vw.gpad])             # (V, d)
            rb -= vw.to_frame @ per_view
        dg = np.diag(self.Hgg)
        Dg = np.maximum(dg, _floor(dg))
        gh = float(self.gg @ hg)                     # g . h and lam h D h, for scaled steps
        dh = float(lam * hg @ (Dg * hg))
        hbs: list[np.ndarray | None] = []
        for sq, Binv, rb in zip(self.seq, invs, rbs, strict=True):
            if sq is None or Binv is None or rb is None:
                hbs.append(None)
                continue
            hb = np.einsum("kij,kj->ki", Binv, rb)
            db = np.einsum("kii->ki", sq.Hbb)
            Db = np.maximum(db, _floor(db))
            gh += float(np.sum(sq.gb * hb))
            dh += float(lam * np.sum(hb * Db * hb))
            hbs.append(hb)
        self.last_step_terms = (gh, dh)
        return hg, hbs, 0.5 * (dh - gh)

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


def _pair_products(YT: np.ndarray, W: np.ndarray, WT: np.ndarray, vw: SeqViews, F: int
                   ) -> np.ndarray:
    """``Hgb Hbb^-1 Hbg`` of one sequence, (F, F): ``sum_k W_a[k] Hbb_k^-1 W_b[k]^T`` over every
    pair of views ``a``, ``b`` of the same frame k, given ``YT = (W Hbb^-1)^T`` (V, d, G) and
    ``WT = W^T`` (V, d, G) per view, both contiguous. A view with itself is summed per run of
    blocks with the same columns (one (G, V_r d) x (V_r d, G) product each, no copies); pairs of
    distinct views, as ``W_b Y_a^T``, per pair of runs in the same way (the pairs sorted by the
    runs of their views once, :func:`_pair_plan`); both are scattered into the matrix by one
    ``bincount`` as ``Q + Q^T`` with the self-products halved."""
    G = YT.shape[2]
    n1 = F + 1
    pa, pb, groups, scatter = _pair_plan(vw, F)
    prod = np.empty((len(vw.runs) + len(groups), G, G))
    for i, (o, k) in enumerate(vw.runs):
        prod[i] = YT[o:k].reshape(-1, G).T @ WT[o:k].reshape(-1, G)
    prod[:len(vw.runs)] *= 0.5
    if groups:
        Wp = WT[pb]                                                   # (P, d, G), sorted pairs
        Yp = YT[pa]
        for j, (lo, hi) in enumerate(groups, start=len(vw.runs)):
            prod[j] = Wp[lo:hi].reshape(-1, G).T @ Yp[lo:hi].reshape(-1, G)
    Q = np.bincount(scatter, prod.ravel(), minlength=n1 * n1).reshape(n1, n1)[:F, :F]
    out: np.ndarray = Q + Q.T
    return out


def _pair_plan(vw: SeqViews, F: int
               ) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int]], np.ndarray]:
    """The pairs of distinct views of a sequence (``vw.pa``, ``vw.pb``) sorted by the runs their
    views belong to, the (first, end) pair of each pair of runs, and the flat indices into the
    padded (F+1, F+1) matrix of each run's self-product then each run pair's product (rows: the
    columns of ``pb``'s run, columns: those of ``pa``'s). Views of one run share their columns,
    so a run pair's products add up in one matrix product. Formed once per sequence."""
    cache = vw.__dict__.get("_pair_plan")
    if cache is not None and cache[0] == F:
        return cache[1]
    n1 = F + 1
    V = len(vw.frame)
    run_of = np.zeros(V, dtype=np.int64)
    first = np.zeros(len(vw.runs), dtype=np.int64)
    for i, (o, k) in enumerate(vw.runs):
        run_of[o:k] = i
        first[i] = o
    nr = max(len(vw.runs), 1)
    key = run_of[vw.pa] * nr + run_of[vw.pb]
    order = np.argsort(key, kind="stable")
    pa, pb, key = vw.pa[order], vw.pb[order], key[order]
    cut = np.flatnonzero(np.diff(key)) + 1
    lo = np.concatenate([[0], cut]).astype(np.int64) if len(key) else np.zeros(0, dtype=np.int64)
    hi = np.concatenate([cut, [len(key)]]).astype(np.int64) if len(key) else lo
    groups = [(int(a), int(b)) for a, b in zip(lo, hi, strict=True)]
    cols = vw.gpad[first] if len(first) else np.zeros((0, vw.G), dtype=np.int64)   # per run
    ra, rb = key[lo] // nr, key[lo] % nr
    scatter = np.concatenate([(cols[:, :, None] * n1 + cols[:, None, :]).ravel(),
                              (cols[rb][:, :, None] * n1 + cols[ra][:, None, :]).ravel()])
    plan = (pa, pb, groups, scatter.astype(np.int64))
    vw.__dict__["_pair_plan"] = (F, plan)
    return plan


def _floor(d: np.ndarray) -> float:
    """Smallest damping weight: keeps the damped matrix definite for zero-information entries."""
    m = float(np.max(d)) if d.size else 0.0
    return max(1e-12 * m, 1e-300)


_SPD_INV_MIN = 100   # blocks from which the stacked elimination beats LAPACK's per-block calls
#                      (measured: 0.9x at 80 6x6 blocks, 1.5x at 223, 2.1x at 683)


def _block_inv(B: np.ndarray) -> np.ndarray:
    """Stack of inverses (K,d,d) of symmetric blocks: :func:`_spd_inv` for stacks of at least
    ``_SPD_INV_MIN`` blocks when every block is numerically positive definite (the damped board
    blocks are), else LU inverses, and guarded pseudo-inverses for singular blocks."""
    if not len(B):
        return B.copy()
    out = _spd_inv(B) if len(B) >= _SPD_INV_MIN else None
    if out is not None:
        return out
    try:
        return np.linalg.inv(B)
    except np.linalg.LinAlgError:
        return _block_pinv(B)


def _spd_inv(B: np.ndarray) -> np.ndarray | None:
    """Inverses of a stack of symmetric positive definite blocks (K, d, d) by Gauss-Jordan
    elimination without pivoting, run over the whole stack at once on (d, d, K) rows (d steps of
    a few numpy calls instead of K LAPACK calls: ~2x faster than ``np.linalg.inv`` on the
    solver's 6x6 stacks). Pivots of a positive definite matrix are positive (the elimination is
    as stable as Cholesky's; residuals ``|X B - I|`` at or below LU's up to condition 1e13);
    None when one is not positive or the result is not finite, for the caller's fallback."""
    d = B.shape[1]
    M = np.ascontiguousarray(B.transpose(1, 2, 0))                 # (d, d, K)
    for i in range(d):
        p = M[i, i]
        if not bool(np.all(p > 0.0)):
            return None
        piv = 1.0 / p
        row = M[i] * piv                                          # the pivot row, scaled
        row[i] = piv
        col = M[:, i].copy()                                      # the pivot column
        col[i] = 0.0
        M -= col[:, None, :] * row[None, :, :]
        M[:, i] = -col * piv
        M[i] = row
    if not bool(np.isfinite(M).all()):
        return None
    out: np.ndarray = np.ascontiguousarray(M.transpose(2, 0, 1))
    return out


def _block_pinv(B: np.ndarray, rcond: float = 1e-12) -> np.ndarray:
    """Stack of symmetric pseudo-inverses (K,d,d) dropping eigenvalues below rcond * largest."""
    if not len(B):
        return B.copy()
    w, V = np.linalg.eigh(B)
    wmax = np.max(np.abs(w), axis=1, keepdims=True)
    keep = w > rcond * wmax
    winv = np.where(keep, 1.0 / np.where(keep, w, 1.0), 0.0)
    return np.einsum("kij,kj,klj->kil", V, winv, V)


_SCIPY_SOLVE_MIN = 400   # from this size on scipy's Cholesky solve: numpy's route costs ~3x
#                          more per solve, which over an LM run outweighs scipy's import (~0.2 s)


def _spd_solve(S: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve the symmetric system by Cholesky; least squares when it is not positive definite.

    Small systems stay in numpy (no scipy import on the solve path): ``np.linalg.cholesky``
    (LAPACK's, on the lower triangle) tells whether ``S`` is positive definite, then
    ``np.linalg.solve`` (LU) solves it; both are backward stable, so the step agrees with a
    Cholesky solve to rounding times the condition number (``S`` is symmetric up to rounding)."""
    n = len(rhs)
    if not n:
        return rhs.copy()
    try:
        if n >= _SCIPY_SOLVE_MIN:
            import scipy.linalg  # deferred: large systems only

            c = scipy.linalg.cho_factor(S, lower=True, check_finite=False)
            out: np.ndarray = scipy.linalg.cho_solve(c, rhs, check_finite=False)
            return out
        np.linalg.cholesky(S)                   # raises LinAlgError when not positive definite
        return np.asarray(np.linalg.solve(S, rhs))
    except (np.linalg.LinAlgError, ValueError):
        sol = np.linalg.lstsq(S, rhs, rcond=1e-14)[0]
        return np.asarray(sol)


def assemble(layout: Layout, evals: list[BlockEval], weights: list[np.ndarray],
             prior: PriorEval, groups: list[BlockEval] | None = None) -> NormalEquations:
    """Normal equations of the weighted whitened residuals (weights (M,) per block, per point).

    Formed per group of blocks (``layout.groups``) on the stacked observations: the per-point
    products are summed into frames and views by precomputed 0/1 scatter operators
    (:class:`~pixart_cli.solver.scatter.Scatter`) and into ``Hgg`` by
    one ``bincount``; only the (2 M, G) x (G, 2 M) products of ``Hgg`` run per run of blocks
    with one camera and columns (``BlockGroup.runs``).
    ``groups`` are the per-group evaluations (:func:`residuals.evaluate_blocks`); without them
    they are stacked from ``evals``."""
    F = layout.n_global
    n1 = F + 1
    Hflat = np.zeros(n1 * n1)
    ggp = np.zeros(n1)
    seq: list[SeqNormal | None] = []
    for s, dof in enumerate(layout.seq_dof):
        if dof:
            K = layout.seq_nfree[s]
            seq.append(SeqNormal(np.zeros((K, dof, dof)), np.zeros((K, dof))))
        else:
            seq.append(None)
    WvT: list[np.ndarray | None] = [    # the couplings transposed per view, (V, d, G)
        None if vw is None else np.zeros((len(vw.frame), layout.seq_dof[s], vw.G))
        for s, vw in enumerate(layout.views)]
    fresh = [True] * len(WvT)            # WvT[s] still all zero (the first group assigns)
    for gi, g in enumerate(layout.groups):
        e = groups[gi] if groups is not None else _stack(layout, g, evals)
        assert e.Jg is not None and g.hgg_scatter is not None
        ww = np.concatenate([weights[b] for b in g.blocks])
        ww = np.where(e.valid, ww, 0.0)
        unit = bool(np.all(ww == 1.0))   # least squares, all points in: no weighting products
        G = g.G
        d = 0 if e.Js is None else e.Js.shape[2]
        # [Js | Jg | r] as evaluated (residuals.BlockEval.Jc): Hgg and gg of a run in one product
        Jc = e.Jc if e.Jc is not None and e.Jc.shape[2] == d + G + 1 else None
        wr = e.r if unit else e.r * ww[:, None]                        # (N, 2)
        assert g.runs is not None
        if G:   # G = 0: every global variable of the chain is constant (nothing to add here)
            Jgw = e.Jg if unit else e.Jg * ww[:, None, None]           # (N, 2, G)
            own = np.empty((len(g.runs), G, G + 1))                    # [Hgg | gg] per run
            for i, (lo, hi, _) in enumerate(g.runs):
                JwT = Jgw[lo:hi].reshape(-1, G).T
                if Jc is not None:
                    own[i] = JwT @ Jc[lo:hi, :, d:].reshape(-1, G + 1)
                else:
                    own[i, :, :G] = JwT @ e.Jg[lo:hi].reshape(-1, G)
                    own[i, :, G] = JwT @ e.r[lo:hi].ravel()          # J^T W r
            Hflat += np.bincount(g.hgg_scatter, own[:, :, :G].ravel(), minlength=n1 * n1)
            assert g.run_gcols is not None
            ggp += np.bincount(g.run_gcols.ravel(), own[:, :, G].ravel(), minlength=n1)
        sq = seq[g.seq]
        if sq is None or e.Js is None or g.to_frame is None:
            continue
        wvt = WvT[g.seq]
        if wvt is not None and g.view_rows is not None and g.view_to_frame is not None and G:
            with_gb = Jc is not None and g.view_contiguous and g.rest_to_frame is None
            if not with_gb:
                sq.gb += g.to_frame @ np.einsum("nid,ni->nd", e.Js, wr)
            _view_products(e, ww, unit, g, sq, wvt, fresh[g.seq], with_gb)
            fresh[g.seq] = False
            if g.rest_to_frame is not None:       # observations of blocks without views
                sq.Hbb += (g.rest_to_frame @ _point_hbb(e.Js, ww)).reshape(-1, d, d)
        else:                                     # per observation, summed by Scatter operators
            sq.gb += g.to_frame @ np.einsum("nid,ni->nd", e.Js, wr)
            N = len(ww)
            Js = np.ascontiguousarray(e.Js)       # contiguous operands: numpy's fast path
            JswT = np.ascontiguousarray((Js * ww[:, None, None]).transpose(0, 2, 1))    # (N, d, 2)
            sq.Hbb += (g.to_frame @ (JswT @ Js).reshape(N, d * d)).reshape(-1, d, d)
            if wvt is not None and g.to_view is not None and G:
                hbg = (JswT @ np.ascontiguousarray(e.Jg)).reshape(N, d * G)  # Js^T W Jg per point
                wvt[:, :, :G] += (g.to_view @ hbg).reshape(-1, d, G)
                fresh[g.seq] = False
    Hgg = Hflat.reshape(n1, n1)[:F, :F].copy()
    gg = ggp[:F].copy()
    if prior.J is not None and len(prior.r):
        Hgg += prior.J.T @ prior.J
        gg += prior.J.T @ prior.r
    Wv = [None if t is None else np.ascontiguousarray(t.transpose(0, 2, 1)) for t in WvT]
    W: list[np.ndarray | None] = []
    for b, bi in enumerate(layout.blocks):
        s = layout.problem.blocks[b].seq
        vw, wv = layout.views[s], Wv[s]
        if vw is None or wv is None or b not in vw.offset:
            W.append(None)
            continue
        o = vw.offset[b]
        W.append(wv[o:o + len(bi.kidx), :len(bi.gcols)])
    ne = NormalEquations(layout, Hgg, gg, seq, W, Wv)
    ne.__dict__["_wvt"] = dict(enumerate(WvT))
    return ne


def _point_hbb(Js: np.ndarray, ww: np.ndarray) -> np.ndarray:
    """``Js^T W Js`` of every observation, (N, d * d)."""
    N, _, d = Js.shape
    Js = np.ascontiguousarray(Js)
    JswT = np.ascontiguousarray((Js * ww[:, None, None]).transpose(0, 2, 1))   # (N, d, 2)
    out: np.ndarray = (JswT @ Js).reshape(N, d * d)    # contiguous operands: numpy's fast path
    return out


def _view_products(e: BlockEval, ww: np.ndarray, unit: bool, g: BlockGroup, sq: SeqNormal,
                   wvt: np.ndarray, fresh: bool = False, with_gb: bool = False) -> None:
    """``Hbb`` and the couplings (transposed, into ``wvt``) of a group's views: each view's rows
    (its observations' 2 residuals each, padded with zero rows to the group's largest view)
    stacked as one (2 P, d + G) matrix, and ``[Js W]^T [Js | Jg]`` formed per view in one batched
    product (a fourth of the items of a per-observation product with 4-point boards, and no
    sparse sum into the views). ``unit``: every weight is 1 (no weighting product); ``fresh``:
    ``wvt`` is still zero (assigned when this group's views are all of them, in order);
    ``with_gb``: ``e.Jc`` holds the residuals as its last column and every observation is in a
    view, so the product's last column is ``Js^T W r`` per view, summed into ``gb`` here."""
    assert e.Js is not None and e.Jg is not None
    assert g.view_rows is not None and g.view_seq is not None and g.view_to_frame is not None
    N, _, d = e.Js.shape
    G = e.Jg.shape[2]
    V, P = g.view_rows.shape
    if g.view_contiguous and e.Jc is not None:       # [Js | Jg (| r)] as evaluated, no copy
        Jc = e.Jc
    else:
        Jc = np.empty((N + 1, 2, d + G))             # [Js | Jg], and a zero row for the padding
        Jc[:N, :, :d] = e.Js
        Jc[:N, :, d:] = e.Jg
        Jc[N] = 0.0
    m = Jc.shape[2] if with_gb else d + G
    if g.view_contiguous:                            # every view P consecutive observations
        Jv = Jc[:N].reshape(V, P, 2, -1)[:, :, :, :m]
        wp = ww.reshape(V, P)
    else:
        wp = np.append(ww, 0.0)[g.view_rows]                                      # (V, P)
        Jv = Jc[g.view_rows]                                                      # (V, P, 2, d+G)
    Jw = Jv[:, :, :, :d] if unit else Jv[:, :, :, :d] * wp[:, :, None, None]
    # transposed or row-strided operands are passed to BLAS as they are (no copies)
    out = np.matmul(Jw.reshape(V, 2 * P, d).transpose(0, 2, 1), Jv.reshape(V, 2 * P, m))
    sq.Hbb += (g.view_to_frame @ np.ascontiguousarray(out[:, :, :d]).reshape(V, d * d)
               ).reshape(-1, d, d)
    if with_gb:
        sq.gb += g.view_to_frame @ out[:, :, d + G]
    if fresh and len(g.view_seq) == len(wvt) and G == wvt.shape[2] \
            and bool(np.all(g.view_seq == np.arange(len(wvt)))):
        wvt[...] = out[:, :, d:d + G]
    else:
        wvt[g.view_seq, :, :G] += out[:, :, d:d + G]


def _stack(layout: Layout, g: BlockGroup, evals: list[BlockEval]) -> BlockEval:
    """The evaluation of group ``g`` stacked from its blocks' evaluations (Jg padded to G)."""
    N = len(g.frame)
    Jg = np.zeros((N, 2, g.G))
    for i, b in enumerate(g.blocks):
        e = evals[b]
        assert e.Jg is not None
        Jg[int(g.start[i]):int(g.start[i + 1]), :, :e.Jg.shape[2]] = e.Jg
    js = [evals[b].Js for b in g.blocks]
    Js: np.ndarray | None = None
    if all(j is not None for j in js):
        Js = np.concatenate(js)   # type: ignore[arg-type]
    return BlockEval(np.concatenate([evals[b].r for b in g.blocks]),
                     np.concatenate([evals[b].valid for b in g.blocks]), Jg, Js)
