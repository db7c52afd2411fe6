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


def mean_transform(Ts: list[np.ndarray]) -> np.ndarray:
    """Chordal mean of the rotations and median of the translations."""
    A = np.asarray(Ts)
    out = np.eye(4)
    out[:3, :3] = geometry.orthonormalize(A[:, :3, :3].sum(axis=0))
    out[:3, 3] = np.median(A[:, :3, 3], axis=0)
    return out


def consensus(per_frame: list[list[np.ndarray]]) -> tuple[np.ndarray, int]:
    """The transform most frames agree on (one candidate per frame may match); (T, inlier frames)."""
    flat = [(i, M) for i, ms in enumerate(per_frame) for M in ms]
    fid = np.array([i for i, _ in flat])
    Ms = np.asarray([M for _, M in flat])
    rng = np.random.default_rng(0)
    hyp = np.arange(len(Ms)) if len(Ms) <= 120 else rng.choice(len(Ms), 120, replace=False)
    best: tuple[int, float, int] = (-1, np.inf, 0)
    n_frames = len(per_frame)
    for h in hyp:
        d = pose_distance(Ms[h], Ms)
        per = np.full(n_frames, np.inf)
        np.minimum.at(per, fid, d)
        inl = int((per < 1.0).sum())
        score = float(np.minimum(per, 1.0).sum())
        if inl > best[0] or (inl == best[0] and score < best[1]):
            best = (inl, score, int(h))
    H = Ms[best[2]]
    for _ in range(2):
        d = pose_distance(H, Ms)
        chosen = []
        for i in range(n_frames):
            sel = np.flatnonzero((fid == i) & (d < 1.0))
            if len(sel):
                chosen.append(Ms[sel[np.argmin(d[sel])]])
        if chosen:
            H = mean_transform(chosen)
    return H, best[0]


def pose_distance(H: np.ndarray, Ms: np.ndarray) -> np.ndarray:
    """Distance of H (4, 4) to each of Ms (N, 4, 4) in units of the consensus tolerances (< 1: agree)."""
    rot = rot_angle(H[:3, :3], Ms[:, :3, :3]) / ROT_TOL_RAD
    tol = TRANS_TOL_REL * np.linalg.norm(H[:3, 3]) + 0.05 * max(1e-3, _scale_hint[0])
    tr = np.linalg.norm(Ms[:, :3, 3] - H[:3, 3], axis=1) / tol
    return np.maximum(rot, tr)
