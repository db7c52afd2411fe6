"""Initial values from partial views (3 of the board's LEDs): cameras placed by resection from
the initialised frames, frames seen only partially by two or more cameras posed by P3P and refined
over all their views (:func:`partial_frames`, step 5 of :mod:`.init`)."""

from __future__ import annotations

import logging

import numpy as np

from pixart_cli import cameras, geometry, pnp
from pixart_cli.solve.batch import FrameViews
from pixart_cli.solve.chains import chain_values, flatten_pose, split_chain
from pixart_cli.solve.consensus import pose_distance_pairs
from pixart_cli.solve.jobio import BlockSpec, ParsedJob

log = logging.getLogger(__name__)


def reprojection_rms(b: BlockSpec, idx: np.ndarray, T_cam_X: np.ndarray, model: str, values: np.ndarray) -> float:
    uv, ok = cameras.get(model).project(values, geometry.transform(T_cam_X, b.X[idx]))
    d2 = np.sum((uv - b.uv[idx]) ** 2, axis=1)
    return float(np.sum(np.where(ok, np.minimum(d2, 1e4), 1e4)))


PARTIAL_MAX_RMS_PX = 5.0    # a partial-view pose is kept when all its points reproject this well,


PARTIAL_AMBIGUITY = 3.0     # ... and no other pose fits within 3x its RMS + 0.5 px


def score_frames(pj: ParsedJob, seq: str, values: list[np.ndarray], T: dict[str, np.ndarray | None],
                  frames: dict[int, np.ndarray]) -> float:
    """Capped reprojection score (px^2, each point capped at 100 px) of ``frames`` over every block
    of ``seq`` whose chain has values: the common yardstick of the starts."""
    if not frames:
        return 0.0
    fv = FrameViews(pj, seq, values, T, frames=frames)
    ids = fv.ids[np.isin(fv.ids, np.fromiter(frames, dtype=np.int64, count=len(frames)))]
    if not len(ids):
        return 0.0
    return float(fv.score(ids, np.asarray([frames[int(f)] for f in ids])).sum())


def partial_frames(pj: ParsedJob, seq: str, values: list[np.ndarray], T: dict[str, np.ndarray | None],
                    frames: dict[int, np.ndarray], full_score: float | None = None
                    ) -> tuple[dict[int, np.ndarray], float]:
    """``frames`` plus the frames no camera saw with 4 or more points but at least two cameras saw
    (with 3 points in one of them): the board pose from P3P (up to 4 solutions) in each camera with
    3 points, mapped through its chain, every candidate refined over all cameras that saw the frame
    (all frames' candidates at once, :meth:`FrameViews.refine`), the one with the smallest RMS
    kept when its RMS is below ``PARTIAL_MAX_RMS_PX`` (or 3x that of the full-view frames) and no
    other candidate that far from it does as well (one camera's 3 points alone are ambiguous).
    Returns those frames and their capped score (:func:`score_frames`: each frame scored once, the
    full-view ones before the partial ones are added; ``full_score``: that of ``frames`` when the
    caller has it)."""
    spec = pj.seqs[seq]
    if full_score is None:
        full_score = score_frames(pj, seq, values, T, frames)
    if spec.constant:
        return frames, full_score
    done = np.fromiter(frames, dtype=np.int64, count=len(frames))
    rest = [b.frame[~np.isin(b.frame, done)] for b in pj.blocks if b.seq == seq]
    rest_ids = np.unique(np.concatenate(rest)) if rest else np.zeros(0, dtype=np.int64)
    fv = FrameViews(pj, seq, values, T, frames=rest_ids)   # the rows of the frames still to pose
    todo = fv.ids[fv.n_cameras() >= 2]
    if not len(todo):
        return frames, full_score
    n_full = sum(int(np.isin(b.frame, done).sum()) for b in pj.blocks if b.seq == seq)
    rms_full = np.sqrt(full_score / max(n_full, 1))
    limit = max(PARTIAL_MAX_RMS_PX, 3.0 * float(rms_full))   # the initial values' own misfit
    heads = {}
    for bi, b in enumerate(pj.blocks):
        if b.seq == seq:
            A, B = chain_values(b.chain, T)
            if A is not None and B is not None:
                heads[bi] = (geometry.invert(A), geometry.invert(B))
    cf, cand_S = _p3p_candidates(pj, fv, values, heads, todo, spec.height_m)
    if not len(cand_S):
        return frames, full_score
    S_all, rms_all = fv.refine(cf, cand_S, flat=spec.height_m is not None)
    # per frame (ascending) its best candidate: the smallest RMS, the first on ties; every frame at once
    order = np.lexsort((np.arange(len(cf)), rms_all, cf))
    fs = cf[order]
    best = order[np.r_[True, fs[1:] != fs[:-1]]]
    ids, rms = cf[best], rms_all[best]
    g = np.searchsorted(ids, cf)                     # each candidate's frame among ids
    good = rms_all <= PARTIAL_AMBIGUITY * rms[g] + 0.5
    far = good & (pose_distance_pairs(S_all[best][g], S_all) > 1.0)
    ambiguous = np.bincount(g[far], minlength=len(ids)) > 0
    keep = (rms <= limit) & ~ambiguous
    if log.isEnabledFor(logging.DEBUG):
        for f, r, amb in zip(ids.tolist(), rms.tolist(), ambiguous.tolist(), strict=True):
            log.debug("frame %d: %s", f, f"partial views, best candidate {r:.1f} px: not initialised"
                      if r > limit else "partial views ambiguous: not initialised" if amb
                      else f"initialised from partial views ({r:.2f} px)")
    out = dict(frames)
    added, S_added = ids[keep], S_all[best[keep]]
    out.update(zip(added.tolist(), S_added, strict=True))
    if len(added):
        log.info("sequence %s: %d frames initialised from partial (3-point) views", seq, len(added))
        full_score += float(fv.score(added, S_added).sum())
    return out, full_score


def _p3p_candidates(pj: ParsedJob, fv: FrameViews, values: list[np.ndarray],
                    heads: dict[int, tuple[np.ndarray, np.ndarray]], todo: np.ndarray,
                    height_m: float | None) -> tuple[np.ndarray, np.ndarray]:
    """The sequence poses S (M, 4, 4) and frames (M,) of every P3P solution (up to 4) of the first
    3 points of each (frame, block) view of the frames ``todo`` with 3 or more points, in frame
    order, then block order (``S = A^-1 C B^-1``; flat at ``height_m`` when given): every view's
    points unprojected in one call per camera, all views solved at once (:func:`pixart_cli.pnp.p3p`,
    the solutions ``cv2.solveP3P`` gives)."""
    rows, kid = fv.gather(todo)
    blk = fv.block[rows]
    order = np.lexsort((np.arange(len(rows)), blk, kid))       # by frame, block, then row order
    rows, kid, blk = rows[order], kid[order], blk[order]
    new = np.r_[True, (kid[1:] != kid[:-1]) | (blk[1:] != blk[:-1])] if len(rows) else np.zeros(0, bool)
    first = np.flatnonzero(new)
    count = np.diff(np.r_[first, len(rows)])
    first = first[(count >= 3) & np.isin(blk[first], list(heads))]
    if not len(first):
        return np.zeros(0, dtype=np.int64), np.zeros((0, 4, 4))
    sel = rows[first[:, None] + np.arange(3)]                     # (V, 3) the views' first 3 points
    cams = fv.cam[sel[:, 0]]
    rays = np.full((len(sel), 3, 3), np.nan)
    for c in np.unique(cams):
        m = cams == c
        r, ok = cameras.get(pj.cams[int(c)].model).unproject(values[int(c)], fv.uv[sel[m]].reshape(-1, 2))
        r, ok = r.reshape(-1, 3, 3), ok.reshape(-1, 3)
        r[~(np.all(ok, axis=1) & np.all(r[:, :, 2] > 1e-6, axis=1))] = np.nan
        rays[m] = r
    usable = np.flatnonzero(np.all(np.isfinite(rays), axis=(1, 2)))
    Ts, found = pnp.p3p(fv.X[sel[usable]], rays[usable])
    at, k = np.nonzero(found)
    if not len(at):
        return np.zeros(0, dtype=np.int64), np.zeros((0, 4, 4))
    va = usable[at]
    C = Ts[at, k]
    vb = blk[first[va]]
    Ainv = np.asarray([heads[int(b)][0] for b in vb])
    Binv = np.asarray([heads[int(b)][1] for b in vb])
    S = Ainv @ C @ Binv
    if height_m is not None:
        S = flatten_pose(S, height_m)
    return todo[kid[first[va]]], S


def resect_unplaced(pj: ParsedJob, seq: str, values: list[np.ndarray], T: dict[str, np.ndarray | None],
                     assigned: set[str], frames: dict[int, np.ndarray]) -> None:
    """Place the cameras the spanning tree could not (no view with 4 or more points, only partial
    ones): their chain head (one free transform) from the board points of the frames already
    initialised, in the sequence's output frame (``S B X``, 3D and not coplanar across presses),
    by ``cv2.solvePnP`` (SQPnP) on the undistorted points; needs 6 points from 2 or more frames."""
    groups: dict[tuple[str, bool, int], list[int]] = {}   # one head, one camera: its blocks together
    for bi, b in enumerate(pj.blocks):   # (a camera's views may come in several blocks, one per
        head, _ = split_chain(b.chain)   # set of absent LEDs)
        if b.seq == seq and len(head) == 1 and head[0][0] not in assigned:
            groups.setdefault((head[0][0], head[0][2], b.camera), []).append(bi)
    for (name, direct, cam), members in groups.items():
        if name in assigned:
            continue
        Xs, uvs, fs = [], [], []
        for bi in members:
            b = pj.blocks[bi]
            Bt = chain_values(b.chain, T)[1]
            use = np.array([int(f) in frames for f in b.frame], dtype=bool)
            if Bt is None or not use.any():
                continue
            rows = np.flatnonzero(use)
            S = np.asarray([frames[int(f)] for f in b.frame[rows]]) @ Bt
            Xs.append(np.einsum("nij,nj->ni", S[:, :3, :3], b.X[rows]) + S[:, :3, 3])
            uvs.append(b.uv[rows])
            fs.append(b.frame[rows])
        if not Xs:
            continue
        Xo, uv, fr = np.concatenate(Xs), np.concatenate(uvs), np.concatenate(fs)
        if len(Xo) < 6 or len(np.unique(fr)) < 2:
            continue
        rays, ok = cameras.get(pj.cams[cam].model).unproject(values[cam], uv)
        ok = ok & (rays[:, 2] > 1e-6)
        if ok.sum() < 6:
            continue
        xn = rays[ok, :2] / rays[ok, 2:3]
        import cv2  # here: a solve without a camera to resect does not load OpenCV (~0.07 s)

        try:
            good, r, t = cv2.solvePnP(Xo[ok].astype(np.float64), xn.reshape(-1, 1, 2).astype(np.float64),
                                      np.eye(3), None, flags=cv2.SOLVEPNP_SQPNP)
        except cv2.error:
            continue
        if not good:
            continue
        A = geometry.rt_to_T(np.concatenate([np.ravel(t), np.ravel(r)]))   # T_cam_out
        T[name] = A if direct else geometry.invert(A)
        assigned.add(name)
        log.info("camera %s: placed from %d points of %d initialised presses (partial views only)",
                 pj.cams[cam].name, int(ok.sum()), len(np.unique(fr)))
