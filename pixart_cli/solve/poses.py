"""Camera poses of a solved problem in the job's reference frame, and their relative (gauge-free)
covariance (:mod:`.relative`)."""

from __future__ import annotations

import logging

import numpy as np

from pixart_cli import geometry
from pixart_cli.solve import relative as relmod
from pixart_cli.solve.build import Mapping
from pixart_cli.solve.chains import compose_links, split_chain
from pixart_cli.solve.jobio import ParsedJob
from pixart_cli.solver import Problem, Solution

log = logging.getLogger(__name__)



def camera_poses(pj: ParsedJob, problem: Problem, mp: Mapping) -> dict[int, tuple[np.ndarray, str | None]]:
    """Job camera index -> (T_ref_cam, pose name when the head is one inverted pose T_ref_cam)."""
    out: dict[int, tuple[np.ndarray, str | None]] = {}
    T: dict[str, np.ndarray | None] = {n: problem.poses[i].T for n, i in mp.pose.items()}
    for jb in mp.block:
        b = pj.blocks[jb]
        if b.camera in out:
            continue
        head, _ = split_chain(b.chain)
        A = compose_links(head, T)
        assert A is not None  # every global pose of a solved problem has a value
        single = head[0][0] if len(head) == 1 and not head[0][2] else None
        out[b.camera] = (geometry.invert(A), single)
    return out


def floor_anchored(pj: ParsedJob) -> bool:
    """True when flat board poses at a known height tie the frame to the floor (roll, pitch fixed)."""
    return any(s.height_m is not None for s in pj.seqs.values())


def relative(pj: ParsedJob, sol: Solution, poses: dict[int, tuple[np.ndarray, str | None]],
             p_ref: np.ndarray | None = None, ell: float | None = None,
             only: set[int] | None = None) -> relmod.RelativePoses | None:
    """The cameras' relative (gauge-free) pose covariance (solve/relative.py): all six rigid
    motions removed, or x, y, z and yaw for a floor-anchored frame."""
    constant = {p.name for p in pj.poses.values() if p.constant}
    names = {k: c.name for k, c in enumerate(pj.cams)}
    return relmod.relative_poses(sol, poses, names, constant, relmod.removed_for(floor_anchored(pj)),
                                 p_ref=p_ref, ell=ell, only=only)
