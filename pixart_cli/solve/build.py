"""A solver :class:`~pixart_cli.solver.Problem` from a parsed job and its initial values."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from pixart_cli.solve.jobio import ParsedJob
from pixart_cli.solver import CameraVar, Link, ObsBlock, PoseVar, Problem, SequenceVar

log = logging.getLogger(__name__)


@dataclass
class Mapping:
    """Where the job's things are in the Problem: camera index -> problem camera index (or absent),
    pose name -> problem pose index, sequence name -> problem sequence index, and for each problem
    block the job block index and the rows of that block's observations used."""

    cam: dict[int, int]
    pose: dict[str, int]
    seq: dict[str, int]
    block: list[int]
    rows: list[np.ndarray]


def build_problem(pj: ParsedJob, values: list[np.ndarray], fixed: list[np.ndarray],
                  poses: dict[str, np.ndarray], seq_T: dict[str, dict[int, np.ndarray]],
                  frame_keep: dict[str, set[int]] | None = None) -> tuple[Problem, Mapping]:
    """The Problem over the blocks with observations in initialised frames.

    ``frame_keep``: per sequence, the only frames to use (cross-validation halves)."""
    cams: list[CameraVar] = []
    cmap: dict[int, int] = {}
    pmap: dict[str, int] = {}
    smap: dict[str, int] = {}
    pvars: list[PoseVar] = []
    svars: list[SequenceVar] = []
    blocks: list[ObsBlock] = []
    bmap: list[int] = []
    rows_used: list[np.ndarray] = []
    for bi, b in enumerate(pj.blocks):
        init = seq_T.get(b.seq, {})
        keep = np.array([int(f) in init for f in b.frame], dtype=bool)
        if frame_keep is not None and b.seq in frame_keep:
            keep &= np.array([int(f) in frame_keep[b.seq] for f in b.frame], dtype=bool)
        if not keep.any():
            continue
        if b.camera not in cmap:
            c = pj.cams[b.camera]
            cmap[b.camera] = len(cams)
            pm = ps = None
            if c.prior_sigma is not None and np.isfinite(c.prior_sigma).any():
                pm = (c.values if c.prior_mean is None else c.prior_mean).copy()
                ps = c.prior_sigma.copy()
            cams.append(CameraVar(c.name, c.model, values[b.camera].copy(), fixed[b.camera].copy(), pm, ps))
        chain: list[Link] = []
        for name, is_seq, direct in b.chain:
            if is_seq:
                if name not in smap:
                    sspec = pj.seqs[name]
                    K = max(init) + 1 if init else 1
                    T = np.tile(np.eye(4), (K, 1, 1))
                    for f, Tf in init.items():
                        T[f] = Tf
                    smap[name] = len(svars)
                    svars.append(SequenceVar(name, T, sspec.constant, sspec.height_m))
                chain.append(Link("seq", smap[name], direct))
            else:
                if name not in pmap:
                    spec = pj.poses[name]
                    pmap[name] = len(pvars)
                    pvars.append(PoseVar(name, poses[name].copy(), spec.constant,
                                         None if spec.prior_T is None else spec.prior_T.copy(),
                                         spec.sigma_m, spec.sigma_rad, spec.prior_rot_weight))
                chain.append(Link("pose", pmap[name], direct))
        rows = np.flatnonzero(keep)
        blocks.append(ObsBlock(cmap[b.camera], chain, smap[b.seq], b.frame[rows].copy(), b.point[rows].copy(),
                               b.X[rows].copy(), b.uv[rows].copy(), b.sigma[rows].copy()))
        bmap.append(bi)
        rows_used.append(rows)
        dropped = len(b.frame) - len(rows)
        if dropped and frame_keep is None:
            log.info("camera %s: %d points in frames that could not be initialised are not used",
                        pj.cams[b.camera].name, dropped)
    problem = Problem(cams, pvars, svars, blocks, loss=pj.loss, loss_scale=pj.loss_scale)
    return problem, Mapping(cmap, pmap, smap, bmap, rows_used)
