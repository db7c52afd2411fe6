"""Initial values from partial views (3 of the board's LEDs): cameras placed by resection from
the initialised frames, frames seen only partially by two or more cameras posed by P3P and refined
over all their views (:func:`partial_frames`, step 5 of :mod:`.init`)."""

from __future__ import annotations

import logging
from collections import defaultdict

import numpy as np

from pixart_cli import cameras, geometry
from pixart_cli.solve.chains import compose_links, flatten_pose, split_chain
from pixart_cli.solve.consensus import pose_distance
from pixart_cli.solve.jobio import BlockSpec, ParsedJob

log = logging.getLogger(__name__)


def reprojection_rms(b: BlockSpec, idx: np.ndarray, T_cam_X: np.ndarray, model: str, values: np.ndarray) -> float:
    uv, ok = cameras.get(model).project(values, geometry.transform(T_cam_X, b.X[idx]))
    d2 = np.sum((uv - b.uv[idx]) ** 2, axis=1)
    return float(np.sum(np.where(ok, np.minimum(d2, 1e4), 1e4)))


PARTIAL_MAX_RMS_PX = 5.0    # a partial-view pose is kept when all its points reproject this well,


PARTIAL_AMBIGUITY = 3.0     # ... and no other pose fits within 3x its RMS + 0.5 px


def _refine_partial(pj: ParsedJob, obs: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]],
                    values: list[np.ndarray], S0: np.ndarray, height_m: float | None
                    ) -> tuple[np.ndarray, float]:
    """The sequence pose ``S0`` (4,4) refined by least squares on the pixel errors of every view of
    the frame (cameras and intrinsics held at their current values; 3 DoF ``[x, y, theta]`` for a
    floor sequence); returns (S, RMS px per point)."""
    from scipy.optimize import least_squares

    flip = height_m is not None and S0[2, 2] < 0
    base = np.diag([1.0, -1.0, -1.0]) if flip else np.eye(3)

    def pose(p: np.ndarray) -> np.ndarray:
        if height_m is None:
            return geometry.rt_to_T(p)
        out = np.eye(4)
        out[:3, :3] = geometry.rot_z(float(p[2])) @ base
        out[:3, 3] = [p[0], p[1], height_m]
        return out

    def res(p: np.ndarray) -> np.ndarray:
        S = pose(p)
        parts = []
        for bi, idx, A, B in obs:
            b = pj.blocks[bi]
            uv, ok = cameras.get(pj.cams[b.camera].model).project(
                values[b.camera], geometry.transform(A @ S @ B, b.X[idx]))
            d = np.where(ok[:, None], uv - b.uv[idx], 100.0)
            parts.append(np.clip(d, -100.0, 100.0).ravel())
        return np.concatenate(parts)

    if height_m is None:
        p0 = geometry.T_to_rt(S0)
    else:
        Rf = S0[:3, :3] @ base
        p0 = np.array([S0[0, 3], S0[1, 3], np.arctan2(Rf[1, 0], Rf[0, 0])])
    try:
        sol = least_squares(res, p0, method="lm", max_nfev=200)
        p = sol.x
    except (ValueError, np.linalg.LinAlgError):
        p = p0
    r = res(p)
    return pose(p), float(np.sqrt(np.sum(r ** 2) / (len(r) / 2)))


def score_frames(pj: ParsedJob, seq: str, values: list[np.ndarray], T: dict[str, np.ndarray | None],
                  frames: dict[int, np.ndarray]) -> float:
    """Capped reprojection score (px^2, each point capped at 100 px) of ``frames`` over every block
    of ``seq`` whose chain has values: the common yardstick of the starts."""
    total = 0.0
    for b in pj.blocks:
        if b.seq != seq:
            continue
        head, tail = split_chain(b.chain)
        A, B = compose_links(head, T), compose_links(tail, T)
        if A is None or B is None:
            continue
        for f in np.unique(b.frame):
            S = frames.get(int(f))
            if S is not None:
                idx = np.flatnonzero(b.frame == f)
                total += reprojection_rms(b, idx, A @ S @ B, pj.cams[b.camera].model, values[b.camera])
    return total


def partial_frames(pj: ParsedJob, seq: str, values: list[np.ndarray], T: dict[str, np.ndarray | None],
                    frames: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
    """``frames`` plus the frames no camera saw with 4 or more points but at least two cameras saw
    (with 3 points in one of them): the board pose from P3P (up to 4 solutions) in each camera with
    3 points, mapped through its chain, the candidate with the smallest reprojection error over all
    cameras that saw the frame, refined there (:func:`_refine_partial`); kept when its RMS is below
    ``PARTIAL_MAX_RMS_PX`` (or 3x that of the full-view frames) and no other
    candidate that far from it does as well (one camera's 3 points alone are ambiguous)."""
    import cv2

    spec = pj.seqs[seq]
    if spec.constant:
        return frames
    views: dict[int, list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]] = defaultdict(list)
    for bi, b in enumerate(pj.blocks):
        if b.seq != seq:
            continue
        head, tail = split_chain(b.chain)
        A, B = compose_links(head, T), compose_links(tail, T)
        if A is None or B is None:
            continue
        for f in np.unique(b.frame):
            if int(f) not in frames:
                views[int(f)].append((bi, np.flatnonzero(b.frame == f), A, B))
    if not views:
        return frames
    n_full = sum(int(np.isin(b.frame, list(frames)).sum()) for b in pj.blocks if b.seq == seq)
    rms_full = np.sqrt(score_frames(pj, seq, values, T, frames) / max(n_full, 1))
    limit = max(PARTIAL_MAX_RMS_PX, 3.0 * float(rms_full))   # the initial values' own misfit
    out = dict(frames)
    for f, obs in sorted(views.items()):
        if len({pj.blocks[bi].camera for bi, _, _, _ in obs}) < 2:
            continue
        options: list[np.ndarray] = []
        for bi, idx, A, B in obs:
            b = pj.blocks[bi]
            if len(idx) < 3:
                continue
            rays, ok = cameras.get(pj.cams[b.camera].model).unproject(values[b.camera], b.uv[idx[:3]])
            if not np.all(ok) or np.any(rays[:, 2] <= 1e-6):
                continue
            xn = rays[:, :2] / rays[:, 2:3]
            try:
                n, rvecs, tvecs = cv2.solveP3P(b.X[idx[:3]].astype(np.float64),
                                               xn.reshape(-1, 1, 2).astype(np.float64), np.eye(3), None,
                                               flags=cv2.SOLVEPNP_P3P)
            except cv2.error:
                continue
            for r, t in zip(rvecs[:n], tvecs[:n], strict=False):
                C = geometry.rt_to_T(np.concatenate([np.ravel(t), np.ravel(r)]))
                S = geometry.invert(A) @ C @ geometry.invert(B)
                options.append(flatten_pose(S, spec.height_m) if spec.height_m is not None else S)
        if not options:
            continue
        refined = [_refine_partial(pj, obs, values, S, spec.height_m) for S in options]
        options = [S for S, _ in refined]
        rms = np.array([r for _, r in refined])
        best = int(np.argmin(rms))
        if rms[best] > limit:
            log.debug("frame %d: partial views, best candidate %.1f px: not initialised", f, rms[best])
            continue
        good = np.asarray([options[k] for k in np.flatnonzero(rms <= PARTIAL_AMBIGUITY * rms[best] + 0.5)])
        if np.any(pose_distance(options[best], good) > 1.0):
            log.debug("frame %d: partial views ambiguous: not initialised", f)
            continue
        out[f] = options[best]
        log.debug("frame %d: initialised from partial views (%.2f px)", f, rms[best])
    n_new = len(out) - len(frames)
    if n_new:
        log.info("sequence %s: %d frames initialised from partial (3-point) views", seq, n_new)
    return out


def resect_unplaced(pj: ParsedJob, seq: str, values: list[np.ndarray], T: dict[str, np.ndarray | None],
                     assigned: set[str], frames: dict[int, np.ndarray]) -> None:
    """Place the cameras the spanning tree could not (no view with 4 or more points, only partial
    ones): their chain head (one free transform) from the board points of the frames already
    initialised, in the sequence's output frame (``S B X``, 3D and not coplanar across presses),
    by ``cv2.solvePnP`` (SQPnP) on the undistorted points; needs 6 points from 2 or more frames."""
    import cv2

    for b in pj.blocks:
        head, tail = split_chain(b.chain)
        if b.seq != seq or len(head) != 1 or head[0][0] in assigned:
            continue
        Bt = compose_links(tail, T)
        if Bt is None:
            continue
        use = np.array([int(f) in frames for f in b.frame], dtype=bool)
        if use.sum() < 6 or len({int(f) for f in b.frame[use]}) < 2:
            continue
        rows = np.flatnonzero(use)
        Xo = np.array([geometry.transform(frames[int(b.frame[r])] @ Bt, b.X[r:r + 1])[0] for r in rows])
        rays, ok = cameras.get(pj.cams[b.camera].model).unproject(values[b.camera], b.uv[rows])
        ok = ok & (rays[:, 2] > 1e-6)
        if ok.sum() < 6:
            continue
        xn = rays[ok, :2] / rays[ok, 2:3]
        try:
            good, r, t = cv2.solvePnP(Xo[ok].astype(np.float64), xn.reshape(-1, 1, 2).astype(np.float64),
                                      np.eye(3), None, flags=cv2.SOLVEPNP_SQPNP)
        except cv2.error:
            continue
        if not good:
            continue
        A = geometry.rt_to_T(np.concatenate([np.ravel(t), np.ravel(r)]))   # T_cam_out
        name, _, direct = head[0]
        T[name] = A if direct else geometry.invert(A)
        assigned.add(name)
        log.info("camera %s: placed from %d points of %d initialised presses (partial views only)",
                 pj.cams[b.camera].name, int(ok.sum()), len({int(f) for f in b.frame[use]}))
