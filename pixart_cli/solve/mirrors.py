"""Board poses caught on the wrong IPPE mirror, found after the solve and re-solved.

Four coplanar LEDs seen by one camera have two pose solutions (IPPE's mirror pair, the board
tilted one way or the other about the line of sight). At the initial intrinsics (the rig's guesses)
both fit the pixels almost equally, so the start may pick the wrong one; LM keeps it (a local
minimum), its points sit ~2 px off at the solved cameras and the outlier rejection drops the press
(simulated lab seed 13: 8 hand presses seen by one camera each, 32 points, 5 % of cam00, the result
rejected by the outlier gate, docs/plan.md). With the solved cameras the pair is told apart easily:
for every 6-DoF board frame with rejected points, both IPPE solutions of each of its views are
scored over all its views (whitened squared residuals, every point counted); when one fits better
than the solved pose by ``MIN_GAIN`` the frame takes it, and the caller re-solves from the solution.
"""

from __future__ import annotations

import logging

import numpy as np

from pixart_cli import cameras, geometry
from pixart_cli.solve.build import Mapping
from pixart_cli.solve.candidates import pnp_candidates
from pixart_cli.solve.jobio import ParsedJob
from pixart_cli.solver import Solution

log = logging.getLogger(__name__)

MIN_GAIN = 0.5        # the other mirror must at most halve the frame's whitened cost
MIN_ANGLE_RAD = 0.05  # and be another pose (not the solved one found again)


def _frame_cost(problem, s: int, f: int, T: np.ndarray) -> float:  # type: ignore[no-untyped-def]
    """Sum over every view of frame f of sequence s of the whitened squared residuals (all its
    points, rejected ones too) with the board pose T_ref_board = T."""
    total = 0.0
    for blk in problem.blocks:
        if blk.seq != s:
            continue
        rows = blk.frame == f
        if not rows.any():
            continue
        pose = problem.poses[blk.chain[0].index]
        cam = problem.cameras[blk.camera]
        Xr = blk.X[rows] @ T[:3, :3].T + T[:3, 3]
        Xc = (Xr - pose.T[:3, 3]) @ pose.T[:3, :3]
        uv, ok = cameras.get(cam.model).project(cam.values, Xc)
        r = (uv - blk.uv[rows]) / np.asarray(blk.sigma, dtype=float)[rows, None]
        d2 = np.where(ok & (Xc[:, 2] > 0), np.sum(r * r, axis=1), 1e6)
        total += float(np.sum(np.minimum(d2, 1e6)))
    return total


def _simple(problem) -> bool:  # type: ignore[no-untyped-def]
    """Every block's chain is [T_ref_cam inverse, its sequence] (a job of pixart job)."""
    return all(len(b.chain) == 2 and b.chain[0].kind == "pose" and not b.chain[0].direct
               and b.chain[1].kind == "seq" and b.chain[1].direct for b in problem.blocks)


def better_mirrors(pj: ParsedJob, sol: Solution, mp: Mapping) -> dict[str, dict[int, np.ndarray]]:
    """Sequence name -> {frame: T_ref_board} of the 6-DoF frames with rejected points whose other
    IPPE mirror (from one of its views, at the solved cameras) fits all its views better by
    MIN_GAIN. Empty when there is none (or the chains are not those of pixart job)."""
    problem = sol.problem
    if not sol.n_outliers or not _simple(problem):
        return {}
    names = {i: n for n, i in mp.seq.items()}
    out: dict[str, dict[int, np.ndarray]] = {}
    for s, seq in enumerate(problem.sequences):
        if seq.constant or seq.planar_z is not None:
            continue
        bad: set[int] = set()
        for b, blk in enumerate(problem.blocks):
            if blk.seq == s and sol.outlier[b].any():
                bad.update(int(f) for f in np.unique(blk.frame[sol.outlier[b]]))
        for f in sorted(bad):
            T0 = seq.T[f]
            c0 = _frame_cost(problem, s, f, T0)
            best, cb = None, c0
            for blk in problem.blocks:
                rows = (blk.frame == f) & (blk.seq == s)
                if rows.sum() < 4:
                    continue
                cam, pose = problem.cameras[blk.camera], problem.poses[blk.chain[0].index]
                for Tcb in pnp_candidates(cam.model, cam.values, blk.X[rows], blk.uv[rows]):
                    T = pose.T @ Tcb
                    ang = float(np.linalg.norm(geometry.matrix_to_rotvec(T[:3, :3] @ T0[:3, :3].T)))
                    c = _frame_cost(problem, s, f, T)
                    if ang > MIN_ANGLE_RAD and c < cb:
                        best, cb = T, c
            if best is not None and cb < MIN_GAIN * c0:
                out.setdefault(names[s], {})[f] = best
                log.info("%s[%d]: the other mirror pose fits its views better (whitened cost %.4g -> "
                         "%.4g); re-solving from it", names[s], f, c0, cb)
    return out


def restart(pj: ParsedJob, sol: Solution, mp: Mapping, flips: dict[str, dict[int, np.ndarray]],
            values: list[np.ndarray]) -> tuple[list[np.ndarray], dict[str, np.ndarray],
                                                 dict[str, dict[int, np.ndarray]]]:
    """(camera values per job camera, global poses, sequence frames) of the solution with the
    ``flips`` applied: the start of the re-solve (``build_problem``'s inputs; fixed flags are the
    caller's, so the weak-direction holds are decided again)."""
    problem = sol.problem
    vals = [v.copy() for v in values]
    for k, pk in mp.cam.items():
        vals[k] = np.asarray(problem.cameras[pk].values, dtype=float).copy()
    poses = {n: problem.poses[i].T.copy() for n, i in mp.pose.items()}
    seq_T: dict[str, dict[int, np.ndarray]] = {}
    for n, i in mp.seq.items():
        used = {int(f) for blk in problem.blocks if blk.seq == i for f in blk.frame}
        seq_T[n] = {f: problem.sequences[i].T[f].copy() for f in sorted(used)}
        seq_T[n].update({f: T.copy() for f, T in flips.get(n, {}).items()})
    return vals, poses, seq_T
