"""Batched evaluation of candidate sequence poses for the initialisation (:mod:`.init`, :mod:`.partial`).

Every view of a frame (block, its points, the chain values ``A`` and ``B`` around the sequence) is
flattened once per sequence into point rows (:class:`FrameViews`); a batch of candidate poses
``S`` (one frame each) is then scored or refined with one projection per camera, no Python loop per
candidate, frame or point. Scores are the same as the per-frame loops they replace: the capped
squared pixel error (``min(d^2, 1e4)`` per point, 1e4 where the model cannot project) and, for the
refinement, the least-squares cost of the per-coordinate errors clipped at 100 px.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable

import numpy as np

from pixart_cli import cameras, geometry
from pixart_cli.cameras.base import BroadcastModel, CameraModel
from pixart_cli.solve.chains import chain_values
from pixart_cli.solve.specs import ParsedJob

CAP_PX2 = 1e4        # capped squared error per point (a point 100 px off, or not projectable)
CLIP_PX = 100.0      # per-coordinate clip of the refinement's residuals
# A candidate's refinement stops when a step lowers its cost by less than this fraction: it is a
# start for the solve, not the solution (on the 2,000-press grid's 450 partial-view candidates 1e-6
# instead of 1e-10 moves no pose by more than 7e-5 and no RMS by 6e-8 of itself, and saves a
# quarter of the refinement, 21 -> 15.5 ms)
REFINE_FTOL = 1e-6


def run_rows(start: np.ndarray, count: np.ndarray) -> np.ndarray:
    """The indices ``start[i] .. start[i] + count[i] - 1`` of every run, one run after the other."""
    return np.repeat(start, count) + np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)


class FrameViews:
    """The point rows of every view of the frames of one sequence whose chain has values
    (``identity_missing``: an unknown ``A`` or ``B`` counts as the identity).

    Per row: the board point after ``B`` (``Y = B X``), the head ``A`` (rotation, translation), the
    camera, the observed pixel; rows grouped by frame (``start``/``count`` per frame id)."""

    def __init__(self, pj: ParsedJob, seq: str, values: list[np.ndarray], T: dict[str, np.ndarray | None],
                 blocks: Iterable[int] | None = None, frames: Iterable[int] | None = None,
                 identity_missing: bool = False) -> None:
        chosen = range(len(pj.blocks)) if blocks is None else list(blocks)
        keep = None if frames is None else np.fromiter((int(f) for f in frames), dtype=np.int64)
        self.pj, self.seq, self.identity_missing = pj, seq, identity_missing
        self._blocks_asked = None if blocks is None else chosen
        self._frames_asked = keep
        self._unvalued: list[int] = []   # blocks left out for an unknown A or B
        parts: list[tuple] = []
        for bi in chosen:
            b = pj.blocks[bi]
            if b.seq != seq or not len(b.frame):
                continue
            A, B = self._chain_values(bi, T)
            if A is None or B is None:
                self._unvalued.append(bi)
                continue
            sel = np.ones(len(b.frame), dtype=bool) if keep is None else np.isin(b.frame, keep)
            if not sel.any():
                continue
            rows = np.flatnonzero(sel)
            Y = geometry.transform(B, b.X[rows])
            parts.append((b.frame[rows].astype(np.int64), Y, b.uv[rows], A, B, b.camera, bi, b.X[rows]))
        self.values = values
        self._groups: list[tuple[CameraModel, np.ndarray | None]] | None = None
        self.models = [c.model for c in pj.cams]
        if not parts:
            self.frame = np.zeros(0, dtype=np.int64)
            self._empty()
            return
        frame = np.concatenate([p[0] for p in parts])
        order = np.argsort(frame, kind="stable")
        n_rows = [len(p[0]) for p in parts]
        self.frame = frame[order]
        self.Y = np.concatenate([p[1] for p in parts])[order]
        self.uv = np.concatenate([p[2] for p in parts])[order]
        self.X = np.concatenate([p[7] for p in parts])[order]
        self.view_blocks = np.asarray([p[6] for p in parts], dtype=np.int64)   # the blocks with rows
        self._B = [p[4] for p in parts]
        self.bpos = np.repeat(np.arange(len(parts)), n_rows)[order]   # each row's place in view_blocks
        self._set_heads(np.asarray([p[3] for p in parts]))
        self.cam = np.concatenate([np.full(n, p[5]) for p, n in zip(parts, n_rows, strict=True)])[order]
        self.block = self.view_blocks[self.bpos]
        ids, start, count = np.unique(self.frame, return_index=True, return_counts=True)
        self.ids, self.starts, self.counts = ids, start, count

    def _chain_values(self, bi: int, T: dict[str, np.ndarray | None]
                      ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The values ``A`` (before the sequence) and ``B`` (after it) of block ``bi``'s chain."""
        A, B = chain_values(self.pj.blocks[bi].chain, T)
        if self.identity_missing:
            A = np.eye(4) if A is None else A
            B = np.eye(4) if B is None else B
        return A, B

    def _set_heads(self, A: np.ndarray) -> None:
        """Every row's head (rotation, translation) from its block's ``A`` (one per view block)."""
        self.Ra = A[:, :3, :3][self.bpos]
        self.ta = A[:, :3, 3][self.bpos]

    def with_heads(self, T: dict[str, np.ndarray | None]) -> FrameViews:
        """The same rows with the heads ``A`` that ``T`` gives (the initialisation's refinement
        rounds move the cameras only): a copy sharing every other array, or a new FrameViews when
        a block's chain values appear, vanish or its ``B`` changes."""
        def rebuilt() -> FrameViews:
            return FrameViews(self.pj, self.seq, self.values, T, blocks=self._blocks_asked,
                              frames=self._frames_asked, identity_missing=self.identity_missing)

        if any(all(v is not None for v in self._chain_values(bi, T)) for bi in self._unvalued):
            return rebuilt()
        A: list[np.ndarray] = []
        for k, bi in enumerate(self.view_blocks.tolist()):
            Ak, Bk = self._chain_values(bi, T)
            if Ak is None or Bk is None or not np.array_equal(Bk, self._B[k]):
                return rebuilt()
            A.append(Ak)
        out = copy.copy(self)
        if len(A):
            out._set_heads(np.asarray(A))
        return out

    def _empty(self) -> None:
        self.view_blocks = np.zeros(0, dtype=np.int64)
        self._B = []
        self.bpos = np.zeros(0, dtype=np.int64)
        self.Y = np.zeros((0, 3))
        self.uv = np.zeros((0, 2))
        self.X = np.zeros((0, 3))
        self.Ra = np.zeros((0, 3, 3))
        self.ta = np.zeros((0, 3))
        self.cam = np.zeros(0, dtype=np.int64)
        self.block = np.zeros(0, dtype=np.int64)
        self.ids = np.zeros(0, dtype=np.int64)
        self.starts = np.zeros(0, dtype=np.int64)
        self.counts = np.zeros(0, dtype=np.int64)

    def n_cameras(self) -> np.ndarray:
        """Per frame of ``ids``: how many cameras saw it."""
        if not len(self.ids):
            return np.zeros(0, dtype=np.int64)
        seen = np.zeros((len(self.ids), int(self.cam.max()) + 1), dtype=bool)
        seen[np.repeat(np.arange(len(self.ids)), self.counts), self.cam] = True   # rows by frame
        return seen.sum(axis=1)

    def gather(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For candidates of the given frames (n,): (row index (M,), candidate of each row (M,))."""
        frames = np.asarray(frames, dtype=np.int64)
        at = np.minimum(np.searchsorted(self.ids, frames), max(len(self.ids) - 1, 0))
        found = self.ids[at] == frames if len(self.ids) else np.zeros(len(frames), dtype=bool)
        st = np.where(found, self.starts[at] if len(self.ids) else 0, 0)
        ct = np.where(found, self.counts[at] if len(self.ids) else 0, 0)
        return run_rows(st, ct), np.repeat(np.arange(len(frames)), ct)

    def project(self, rows: np.ndarray, P: np.ndarray, jac: bool = False
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Project camera-frame points P (M, 3) of ``rows`` each with its camera."""
        cam = self.cam[rows]
        groups = self._model_groups()
        if len(groups) == 1 and groups[0][1] is not None:   # one model with broadcast formulas
            return self._project_broadcast(groups[0][0], groups[0][1], cam, P, jac)
        uv = np.zeros((len(rows), 2))
        ok = np.zeros(len(rows), dtype=bool)
        J = np.zeros((len(rows), 2, 3)) if jac else None
        for model, V in groups:
            of_model = np.isin(cam, [c for c, n in enumerate(self.models) if n == model.name])
            if V is not None:
                uv[of_model], ok[of_model], Jm = self._project_broadcast(model, V, cam[of_model],
                                                                         P[of_model], jac)
                if J is not None:
                    J[of_model] = Jm
                continue
            for c in np.unique(cam[of_model]):
                m = cam == c
                if J is not None:
                    uv[m], ok[m], J[m], _ = model.project_jacobian(self.values[int(c)], P[m])
                else:
                    uv[m], ok[m] = model.project(self.values[int(c)], P[m])
        return uv, ok, J

    def _model_groups(self) -> list[tuple[CameraModel, np.ndarray | None]]:
        """The camera models of the rows' cameras and, for a model whose formulas broadcast over
        per-point parameters, every camera's parameters as rows (cameras of other models: zeros)."""
        if self._groups is None:
            used = sorted({self.models[int(c)] for c in np.unique(self.cam)})
            self._groups = []
            for name in used:
                model = cameras.get(name)
                V = None
                if isinstance(model, BroadcastModel):
                    V = np.zeros((len(self.models), model.n_params))
                    for c, n in enumerate(self.models):
                        if n == name:
                            V[c] = model.values_of(self.values[c])
                self._groups.append((model, V))
        return self._groups

    @staticmethod
    def _project_broadcast(model: CameraModel, V: np.ndarray, cam: np.ndarray, P: np.ndarray,
                           jac: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Every point projected by its own camera's parameters in one pass (the model's
        ``project_jacobian`` per camera, point for point: d(uv)/dX zero where not projectable)."""
        assert isinstance(model, BroadcastModel)
        uv, ok, JX, _ = model._formulas(V[cam].T, P, jac)
        if JX is not None:
            JX[~ok] = 0.0
        return uv, ok, JX

    def score(self, frames: np.ndarray, S: np.ndarray) -> np.ndarray:
        """Capped reprojection score (px^2) of each candidate pose S (n, 4, 4) of ``frames`` (n,)
        over every view of its frame (0 for a frame without views)."""
        frames = np.asarray(frames, dtype=np.int64)
        out = np.zeros(len(frames))
        if not len(frames):
            return out
        rows, kid = self.gather(frames)
        if not len(rows):
            return out
        Z = np.einsum("nij,nj->ni", S[kid, :3, :3], self.Y[rows]) + S[kid, :3, 3]
        P = np.einsum("nij,nj->ni", self.Ra[rows], Z) + self.ta[rows]
        uv, ok, _ = self.project(rows, P)
        d2 = np.sum((uv - self.uv[rows]) ** 2, axis=1)
        per = np.where(ok, np.minimum(d2, CAP_PX2), CAP_PX2)
        return np.bincount(kid, weights=per, minlength=len(frames))

    def refine(self, frames: np.ndarray, S0: np.ndarray, flat: bool, iterations: int = 100
               ) -> tuple[np.ndarray, np.ndarray]:
        """Candidate poses S0 (n, 4, 4) refined by Levenberg-Marquardt on the pixel errors of every
        view of their frame (per coordinate, clipped at 100 px; 100 where not projectable), all
        candidates at once; ``flat``: only x, y and the rotation about z move (a floor sequence).
        Returns (S (n, 4, 4), RMS px per point (n,))."""
        frames = np.asarray(frames, dtype=np.int64)
        n = len(frames)
        rows, kid = self.gather(frames)
        npts = np.bincount(kid, minlength=n).astype(float)
        if n == 0 or np.any(npts == 0):
            raise ValueError("every candidate needs a frame with views")
        seg = np.r_[0, np.cumsum(npts[:-1])].astype(np.int64)
        R = S0[:, :3, :3].copy()
        t = S0[:, :3, 3].copy()
        free = np.array([1, 1, 0, 0, 0, 1.0]) if flat else np.ones(6)
        cnt = npts.astype(np.int64)

        def residual(c: np.ndarray, R: np.ndarray, t: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
            """Residuals (m, 2), cost per candidate, Jacobian (m, 2, 6) and segment starts of the
            candidates ``c`` (poses R, t of those candidates)."""
            ct = cnt[c]
            local = np.repeat(np.arange(len(c)), ct)
            r = rows[run_rows(seg[c], ct)]
            Ra = self.Ra[r]
            RY = np.einsum("nij,nj->ni", R[local], self.Y[r])
            P = np.einsum("nij,nj->ni", Ra, RY + t[local]) + self.ta[r]
            uv, ok, JX = self.project(r, P, True)
            d = np.where(ok[:, None], uv - self.uv[r], CLIP_PX)
            clipped = np.abs(d) >= CLIP_PX
            d = np.clip(d, -CLIP_PX, CLIP_PX)
            cost = np.bincount(local, weights=np.sum(d * d, axis=1), minlength=len(c))
            assert JX is not None
            JZ = JX @ Ra                                          # d uv / d Z (m, 2, 3)
            J = np.concatenate([JZ, -JZ @ geometry.skew(RY)], axis=2) * free   # [dt, w]
            J[clipped] = 0.0
            return d, cost, J, np.r_[0, np.cumsum(ct[:-1])].astype(np.int64)

        lam = np.full(n, 1e-3)
        c = np.arange(n)               # the candidates still moving
        d, cost_c, J, sg = residual(c, R, t)
        cost = cost_c.copy()
        for _ in range(iterations):
            if not len(c):
                break
            H = np.add.reduceat(J.transpose(0, 2, 1) @ J, sg, axis=0)   # rows sorted by candidate
            g = np.add.reduceat(np.einsum("mki,mk->mi", J, d), sg, axis=0)
            diag = np.einsum("nii->ni", H)
            Hd = H + (lam[c, None] * np.maximum(diag, 1e-9) + (1.0 - free))[:, :, None] * np.eye(6)
            try:
                step = -np.linalg.solve(Hd, g[:, :, None])[:, :, 0] * free
            except np.linalg.LinAlgError:
                break
            Rn = geometry.rotvec_to_matrix(step[:, 3:]) @ R[c]
            tn = t[c] + step[:, :3]
            dn, cn, Jn, _ = residual(c, Rn, tn)
            better = cn < cost[c]
            small = np.linalg.norm(step, axis=1) < 1e-12 * (1.0 + np.linalg.norm(t[c], axis=1))
            converged = better & ((cost[c] - cn) <= REFINE_FTOL * cost[c])
            cb = c[better]
            R[cb], t[cb], cost[cb] = Rn[better], tn[better], cn[better]
            lam[c] = np.where(better, np.maximum(lam[c] / 10.0, 1e-12), np.minimum(lam[c] * 10.0, 1e12))
            rb = np.repeat(better, cnt[c])
            d[rb], J[rb] = dn[rb], Jn[rb]
            stay = ~(converged | small | (lam[c] >= 1e12) | (cost[c] <= 0))
            if not stay.all():
                keep = np.repeat(stay, cnt[c])
                d, J = d[keep], J[keep]
                c = c[stay]
                sg = np.r_[0, np.cumsum(cnt[c][:-1])].astype(np.int64)
        S = np.zeros((n, 4, 4))
        S[:, :3, :3], S[:, :3, 3], S[:, 3, 3] = R, t, 1.0
        return S, np.sqrt(cost / np.maximum(npts, 1.0))
