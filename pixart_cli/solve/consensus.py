"""Agreement of candidate poses: the distance in units of the tolerances, the chordal mean, and the
transform most frames agree on (mirror consensus of the initialisation, :mod:`.init`)."""

from __future__ import annotations

import numpy as np

from pixart_cli import geometry

ROT_TOL_RAD = 0.15      # mirror-consensus inlier: rotation within this
TRANS_TOL_REL = 0.15    # and translation within this fraction of its length (+ 0.05 board sizes)

_scale_hint = [1.0]     # board size (m), set per solve: translation tolerances scale with it


def set_scale_hint(board_m: float) -> None:
    """Set the board size the translation tolerances scale with (once per solve, by ``init.starts``)."""
    _scale_hint[0] = float(board_m)


def rot_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    tr = np.einsum("ij,nij->n", Ra, Rb)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def mean_transform(Ts: list[np.ndarray] | np.ndarray) -> np.ndarray:
    """Chordal mean of the rotations and median of the translations of Ts (a list or (n, 4, 4))."""
    A = np.asarray(Ts)
    out = np.eye(4)
    out[:3, :3] = geometry.orthonormalize(A[:, :3, :3].sum(axis=0))
    out[:3, 3] = np.median(A[:, :3, 3], axis=0)
    return out


HYPOTHESES = 120   # candidates tried as the consensus (all of them when there are fewer)


def consensus_stack(fid: np.ndarray, Ms: np.ndarray, n_frames: int) -> tuple[np.ndarray, int]:
    """The transform most frames agree on (one candidate per frame may match) and its number of
    inlier frames, from candidates ``Ms`` (N, 4, 4) of frames ``fid`` (N,), sorted by frame, of
    ``n_frames`` frames: every hypothesis scored at once (its inlier frames, then the summed capped distance of each
    frame's nearest candidate; the first on ties), then twice the chordal mean of each frame's
    nearest inlier."""
    if not len(Ms):
        raise ValueError("consensus of no candidates")
    hyp = np.arange(len(Ms)) if len(Ms) <= HYPOTHESES else spread(len(Ms), HYPOTHESES)
    d = pose_distances(Ms[hyp], Ms)                                   # (H, N)
    frames, first = np.unique(fid, return_index=True)
    per = np.full((len(hyp), n_frames), np.inf)
    per[:, frames] = np.minimum.reduceat(d, first, axis=1)
    inl = (per < 1.0).sum(axis=1)
    score = np.minimum(per, 1.0).sum(axis=1)
    best = int(np.lexsort((np.arange(len(hyp)), score, -inl))[0])
    H = Ms[hyp[best]]
    for _ in range(2):
        dh = pose_distances(H[None], Ms)[0]
        near = np.lexsort((dh, fid))                                   # per frame, nearest first
        near = near[dh[near] < 1.0]
        pick = near[np.r_[True, fid[near][1:] != fid[near][:-1]]] if len(near) else near
        if len(pick):
            H = mean_transform(Ms[pick])
    return H, int(inl[best])


GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


def spread(n: int, k: int) -> np.ndarray:
    """``k`` distinct indices of ``0..n-1`` spread over the range by the golden-ratio sequence
    (deterministic like a seeded sample, without numpy.random's import, and without the aliasing of
    a fixed stride with the candidates' period: 2 or 4 mirror combinations per frame)."""
    idx = np.unique(np.floor(((np.arange(k) * GOLDEN) % 1.0) * n).astype(np.int64))
    if len(idx) < k:   # collisions (k close to n): the first unused indices make up the count
        idx = np.union1d(idx, np.setdiff1d(np.arange(n), idx)[:k - len(idx)])
    return idx


def _in_tolerances(tr: np.ndarray, th: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Distance in units of the consensus tolerances from the traces ``tr`` of R_h^T R_m, the
    translations ``th`` of the H poses (shaped to broadcast against ``tr``) and the offsets
    ``dist``: the larger of the rotation angle over ROT_TOL_RAD and the offset over TRANS_TOL_REL
    of H's translation plus 0.05 board sizes."""
    rot = np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)) / ROT_TOL_RAD
    tol = TRANS_TOL_REL * np.linalg.norm(th, axis=-1) + 0.05 * max(1e-3, _scale_hint[0])
    return np.maximum(rot, dist / tol)


def pose_distance_pairs(Hs: np.ndarray, Ms: np.ndarray) -> np.ndarray:
    """(N,) distance of each Hs[i] to Ms[i] (both (N, 4, 4)), as :func:`pose_distances` (to rounding:
    the trace and the offset are summed element by element, not by a matrix product)."""
    tr = np.einsum("nij,nij->n", Hs[:, :3, :3], Ms[:, :3, :3])
    return _in_tolerances(tr, Hs[:, :3, 3], np.linalg.norm(Ms[:, :3, 3] - Hs[:, :3, 3], axis=1))


def pose_distances(Hs: np.ndarray, Ms: np.ndarray) -> np.ndarray:
    """(K, N) distances of each of Hs (K, 4, 4) to each of Ms (N, 4, 4) in units of the consensus
    tolerances (< 1: agree, :func:`_in_tolerances`)."""
    tr = Hs[:, :3, :3].reshape(len(Hs), 9) @ Ms[:, :3, :3].reshape(len(Ms), 9).T
    th, tm = Hs[:, :3, 3], Ms[:, :3, 3]   # |m - h|^2 expanded: one product, no (K, N, 3) stack
    d2 = np.sum(tm * tm, axis=1)[None, :] + np.sum(th * th, axis=1)[:, None] - 2.0 * (th @ tm.T)
    return _in_tolerances(tr, th[:, None, :], np.sqrt(np.maximum(d2, 0.0)))
