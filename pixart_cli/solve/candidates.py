"""Step 1 of the initialisation (:mod:`.init`): per observation (block, frame) with 4 or more
points, both planar poses of the board in the camera (IPPE, :func:`pixart_cli.pnp.ippe`, on the
points undistorted by the camera model's ``unproject``), every view of the job with the same number
of points posed in one stack; and the candidates of a block as arrays (:class:`BlockCands`) for
the spanning tree's edges and the frame scorings."""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from pixart_cli import cameras, geometry, pnp
from pixart_cli.solve.jobio import ParsedJob


def pnp_candidates(model: str, values: np.ndarray, X: np.ndarray, uv: np.ndarray) -> list[np.ndarray]:
    """Board poses T_cam_X (4,4) of one view, >= 4 coplanar points (z = 0 in X): both IPPE
    solutions that put every usable point in front (:func:`observation_candidates`' rules)."""
    rays, ok = cameras.get(model).unproject(values, uv)
    use = _usable(rays, ok)
    if use.sum() < 4:
        return []
    Ts, good = _ippe_front(X[use][None], _normalised(rays[use])[None])
    return [Ts[0, k] for k in range(2) if good[0, k]]


def _usable(rays: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Points whose ray exists and points forward (a view needs 4 of them)."""
    return ok & (rays[:, 2] > 1e-6)


def _normalised(rays: np.ndarray) -> np.ndarray:
    return rays[..., :2] / rays[..., 2:3]


def _ippe_front(Xs: np.ndarray, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both IPPE poses (N, 2, 4, 4) of boards Xs (N, n, 3) seen at normalised points xs (N, n, 2),
    and which of them (N, 2) are finite and put every point in front of the camera."""
    Ts, err = pnp.ippe(Xs, xs)
    z = Ts[:, :, 2, :3] @ Xs.transpose(0, 2, 1) + Ts[:, :, 2, 3:4]
    return Ts, np.isfinite(err) & (z.min(axis=2) > 0) & np.all(np.isfinite(Ts), axis=(2, 3))


def observation_candidates(pj: ParsedJob, values: list[np.ndarray]) -> list[dict[int, list[np.ndarray]]]:
    """Per block: frame -> candidate T_cam_X (chain value A S B) from PnP (each block's points
    unprojected once; every view of the job with the same number of usable points posed in one
    stack; a view needs 4 points whose ray exists and points forward, a pose all of them in front)."""
    groups: dict[int, list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]] = defaultdict(list)
    for bi, b in enumerate(pj.blocks):
        if not len(b.frame):
            continue
        rays, ok = cameras.get(pj.cams[b.camera].model).unproject(values[b.camera], b.uv)
        use = _usable(rays, ok)
        order = np.argsort(b.frame, kind="stable")
        frames, first, count = np.unique(b.frame[order], return_index=True, return_counts=True)
        used = np.add.reduceat(use[order].astype(np.int64), first)
        view = np.repeat(np.arange(len(frames)), count)            # of each sorted row
        posable = (count >= 4) & (used >= 4)
        for n in np.unique(used[posable]).tolist():
            sel = posable & (used == n)
            rows = order[use[order] & sel[view]]                     # by frame, in row order
            groups[n].append((bi, frames[sel], b.X[rows].reshape(-1, n, 3),
                              _normalised(rays[rows]).reshape(-1, n, 2)))
    found: list[list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = [[] for _ in pj.blocks]
    for parts in groups.values():
        Ts, good = _ippe_front(np.concatenate([p[2] for p in parts]), np.concatenate([p[3] for p in parts]))
        at = 0
        for bi, fr, _, _ in parts:
            found[bi].append((fr, Ts[at:at + len(fr)], good[at:at + len(fr)]))
            at += len(fr)
    return [_block_cands(views) for views in found]


def _block_cands(views: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> BlockCands:
    """A block's candidates from its views' IPPE poses (frames (V,), poses (V, 2, 4, 4), usable
    (V, 2)), in frame order: the stack made from the arrays, not from the dict."""
    if not views:
        return BlockCands()
    fr = np.concatenate([v[0] for v in views])
    Ts = np.concatenate([v[1] for v in views])
    good = np.concatenate([v[2] for v in views])
    keep = good.any(axis=1)
    order = np.argsort(fr[keep], kind="stable")   # a frame is in one view of a block
    fr, Ts, good = fr[keep][order], Ts[keep][order], good[keep][order]
    C = Ts[good]                                  # view by view, solution 0 before 1
    count = good.sum(axis=1).astype(np.int64)
    start = np.cumsum(count) - count
    out = BlockCands((f, list(C[s:s + n])) for f, s, n in zip(fr.tolist(), start.tolist(), count.tolist(),
                                                              strict=True))
    out._stack = CandStack(fr.astype(np.int64), count, start, C)
    return out


class CandStack:
    """A block's candidates as arrays: frame ids (sorted), each frame's count and first candidate,
    every candidate (frame by frame) and its inverse."""

    def __init__(self, frames: np.ndarray, count: np.ndarray, start: np.ndarray, C: np.ndarray) -> None:
        self.frames, self.count, self.start, self.C = frames, count, start, C
        self.C_inv = geometry.invert(self.C)
        self.cand_frames = np.repeat(self.frames, self.count)   # each candidate's frame
        self.cand_place = np.arange(len(self.C)) - np.repeat(self.start, self.count)   # its place there

    @classmethod
    def of(cls, cand: dict[int, list[np.ndarray]]) -> CandStack:
        """The arrays of candidates given as frame -> poses."""
        frames = np.asarray(sorted(cand), dtype=np.int64)
        count = np.asarray([len(cand[int(f)]) for f in frames], dtype=np.int64)
        C = np.asarray([c for f in frames for c in cand[int(f)]]).reshape(-1, 4, 4)
        return cls(frames, count, np.cumsum(count) - count, C)


class BlockCands(dict[int, list[np.ndarray]]):
    """A block's candidates, frame -> poses (frames in increasing order), with their arrays built
    once (:class:`CandStack`) for the scorings and the spanning tree."""

    _stack: CandStack | None = None

    @property
    def stack(self) -> CandStack:
        if self._stack is None:
            self._stack = CandStack.of(self)
        return self._stack


def stack_of(cand: dict[int, list[np.ndarray]]) -> CandStack:
    return cand.stack if isinstance(cand, BlockCands) else CandStack.of(cand)


def edge_candidates(sa: CandStack, sb: CandStack, BbBa: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """The head of block b relative to block a's, ``Tb B_b^-1 B_a Ta^-1``, for every pair of their
    candidates of each shared frame (frame order, b's candidate then a's): (shared frame index of
    each, the transforms (N, 4, 4), number of shared frames)."""
    shared, ia, ib = np.intersect1d(sa.frames, sb.frames, assume_unique=True, return_indices=True)
    na, nb = sa.count[ia], sb.count[ib]
    per = na * nb
    fid = np.repeat(np.arange(len(shared)), per)
    local = np.arange(int(per.sum())) - np.repeat(np.cumsum(per) - per, per)
    ka = sa.start[ia][fid] + local % na[fid]
    kb = sb.start[ib][fid] + local // na[fid]
    return fid, sb.C[kb] @ BbBa @ sa.C_inv[ka], len(shared)
