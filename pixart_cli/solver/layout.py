"""Packing of the free parameters of a :class:`Problem` and the solver's working state.

Two groups of parameters (docs/solver.md):

- *global* parameters, a dense vector of length ``n_global``: for each camera its free intrinsics
  (registry order, fixed entries skipped), then for each non-constant global pose 6 components
  ``[dtx, dty, dtz, drx, dry, drz]`` of the perturbation ``t <- t + dt``, ``R <- Exp(dr) R``;
- *board* (sequence) parameters, eliminated by the Schur complement: for each non-constant
  sequence, for each of its *free* frames, 6 such components, or 3 ``[dx, dy, dtheta]`` for a planar
  sequence (the board stays at ``z = planar_z`` of the output frame, ``R <- Rz(dtheta) R``).

A frame of a sequence is free when it is observed by enough points to fix it (3 points for a 6-DoF
pose, 2 for a planar one); the observations of an under-observed frame are not used (reported in
``Layout.dropped_frames``), since such a frame would make the normal equations singular.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from pixart_cli import cameras
from pixart_cli.cameras.base import CameraModel
from pixart_cli.geometry import rotvec_to_matrix
from pixart_cli.solver.groups import SeqViews, group_indices, groups, seq_views
from pixart_cli.solver.problem import ObsBlock, Problem

log = logging.getLogger(__name__)

POSE_COMPONENTS = ("tx", "ty", "tz", "rx", "ry", "rz")
PLANAR_COLUMNS = np.array([0, 1, 5])   # planar [x, y, theta] = columns of the 6-DoF perturbation
MIN_POINTS = {6: 3, 3: 2}              # points needed to fix a board frame of 6 or 3 DoF


@dataclass
class State:
    """The current values of all variables (copies; the Problem is not touched while solving).

    ``values`` per camera (P,); ``T`` per global pose (4,4); ``seqT`` per sequence (K,4,4).
    """

    values: list[np.ndarray]
    T: list[np.ndarray]
    seqT: list[np.ndarray]

    def copy(self) -> State:
        return State([v.copy() for v in self.values], [t.copy() for t in self.T],
                     [s.copy() for s in self.seqT])


@dataclass
class BlockIndex:
    """Precomputed indexing of one observation block.

    ``used`` (M,) bool: finite observation in a usable frame; ``gcols`` global columns of the
    block's Jacobian (camera free intrinsics, then the non-constant poses of the chain, 6 each, in
    first-appearance order); ``cam_cols`` positions in the camera's parameter vector of the free
    intrinsics; ``link_cols[i]`` offset into ``gcols`` of chain link i's 6 columns (or -1);
    ``bidx`` (M,) index of each observation's frame among the sequence's free frames (-1 if none);
    ``kidx`` (K_b,) the distinct free frames the block sees (sorted). ``X`` (M,3), ``uv`` (M,2) and
    ``inv_s`` (M,) are the block's points, observations and 1/sigma, zero where not used.
    """

    used: np.ndarray
    gcols: np.ndarray
    cam_cols: np.ndarray
    link_cols: list[int]
    bidx: np.ndarray
    kidx: np.ndarray
    X: np.ndarray
    uv: np.ndarray
    inv_s: np.ndarray


@dataclass
class PriorIndex:
    """The soft priors as fixed arrays: intrinsics (``cam_cam``, ``cam_param`` the camera and
    parameter of each prior residual, ``cam_col`` its global column, ``cam_mean``, ``cam_sigma``);
    poses (``pose`` the pose indices with a prior, ``pose_col`` their first global column, ``Tp``
    (P, 4, 4) the prior, ``sm``/``sr`` (P, 3) sigmas with inf where none, ``WR`` (P, 3, 3) the
    rotation weight times the prior rotation or None, ``pose_keep`` (P, 6) which of the
    [t, r] components are residuals)."""

    cam_cam: np.ndarray
    cam_param: np.ndarray
    cam_col: np.ndarray
    cam_mean: np.ndarray
    cam_sigma: np.ndarray
    pose: np.ndarray
    pose_col: np.ndarray
    Tp: np.ndarray
    sm: np.ndarray
    sr: np.ndarray
    WR: np.ndarray | None
    pose_keep: np.ndarray


def _finite_sigma(s: np.ndarray | None, n: int) -> np.ndarray:
    if s is None:
        return np.full(n, np.inf)
    a = np.asarray(s, dtype=float).reshape(n)
    return np.where(np.isfinite(a) & (a > 0), a, np.inf)


def _priors(layout: Layout) -> PriorIndex:
    p = layout.problem
    cc: list[int] = []
    cp: list[int] = []
    col: list[int] = []
    mean: list[float] = []
    sig: list[float] = []
    for c, cam in enumerate(p.cameras):
        if cam.prior_mean is None or cam.prior_sigma is None:
            continue
        sg = _finite_sigma(cam.prior_sigma, len(cam.values))
        mn = np.asarray(cam.prior_mean, dtype=float)
        for k, j in enumerate(layout.cam_free[c]):
            if np.isfinite(sg[j]):
                cc.append(c)
                cp.append(int(j))
                col.append(layout.cam_offset[c] + k)
                mean.append(float(mn[j]))
                sig.append(float(sg[j]))
    poses = [i for i, q in enumerate(p.poses) if layout.pose_offset[i] >= 0 and q.prior_T is not None]
    Tp = np.array([np.asarray(p.poses[i].prior_T, dtype=float) for i in poses]).reshape(-1, 4, 4)
    sm = np.array([_finite_sigma(p.poses[i].prior_sigma_m, 3) for i in poses]).reshape(-1, 3)
    sr = np.array([_finite_sigma(p.poses[i].prior_sigma_rad, 3) for i in poses]).reshape(-1, 3)
    WR = None
    if any(p.poses[i].prior_rot_weight is not None for i in poses):
        WR = np.array([(np.eye(3) if p.poses[i].prior_rot_weight is None
                        else np.asarray(p.poses[i].prior_rot_weight, dtype=float)) @ Tp[n, :3, :3]
                       for n, i in enumerate(poses)])
        # a pose without its own weight keeps the plain log residual
        for n, i in enumerate(poses):
            if p.poses[i].prior_rot_weight is None:
                WR[n] = np.eye(3)
    keep = np.concatenate([np.isfinite(sm), np.isfinite(sr)], axis=1)
    return PriorIndex(np.array(cc, dtype=np.int64), np.array(cp, dtype=np.int64),
                      np.array(col, dtype=np.int64), np.array(mean), np.array(sig),
                      np.array(poses, dtype=np.int64),
                      np.array([layout.pose_offset[i] for i in poses], dtype=np.int64),
                      Tp, sm, sr, WR, keep)


def _usable_observations(problem: Problem) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per block which observations are usable (finite point and observation, positive sigma),
    and per sequence how many usable points see each of its frames."""
    counts = [np.zeros(len(s.T), dtype=np.int64) for s in problem.sequences]
    usable: list[np.ndarray] = []
    for blk in problem.blocks:
        frame = np.asarray(blk.frame, dtype=np.int64)
        ok = (np.all(np.isfinite(blk.uv), axis=1) & np.all(np.isfinite(blk.X), axis=1)
              & np.isfinite(blk.sigma) & (blk.sigma > 0))
        usable.append(ok)
        np.add.at(counts[blk.seq], frame[ok], 1)
    return usable, counts


class Layout:
    """Parameter layout of a problem; see the module docstring."""

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        self.models: list[CameraModel] = [cameras.get(c.model) for c in problem.cameras]
        self.cam_bounds = [m.bounds() for m in self.models]
        self._validate()
        self._global_columns()
        usable, counts = _usable_observations(problem)
        self._free_frames(counts)
        self.blocks: list[BlockIndex] = [
            self._block_index(blk, ok) for blk, ok in zip(problem.blocks, usable, strict=True)]
        self.groups = groups(self)
        self.priors = _priors(self)
        # the views (block, frame) of each non-constant sequence, for the batched Schur product
        self.views: list[SeqViews | None] = [
            seq_views(self, s) if dof else None for s, dof in enumerate(self.seq_dof)]
        for g in self.groups:
            group_indices(self, g)
        self.n_used = int(sum(b.used.sum() for b in self.blocks))

    # ------------------------------------------------------------------ building
    def _global_columns(self) -> None:
        """The global vector: ``names``, ``n_global``, bounds (``lower``/``upper`` and their
        arrays, ``bounded``); the cameras' free intrinsics first, then the free poses."""
        names = self._camera_columns()
        self._pose_columns(names)
        self.names = names
        self.n_global = len(names)
        self.lower_arr = np.array(self.lower, dtype=float)
        self.upper_arr = np.array(self.upper, dtype=float)
        self.bounded = np.isfinite(self.lower_arr) | np.isfinite(self.upper_arr)

    def _camera_columns(self) -> list[str]:
        """Columns of each camera's free intrinsics (``cam_free``, ``cam_offset``) with the model's
        bounds; returns their names."""
        names: list[str] = []
        self.cam_free: list[np.ndarray] = []
        self.cam_offset: list[int] = []
        self.lower: list[float] = []
        self.upper: list[float] = []
        for cam, model in zip(self.problem.cameras, self.models, strict=True):
            free = np.flatnonzero(~np.asarray(cam.fixed, dtype=bool))
            self.cam_free.append(free)
            self.cam_offset.append(len(names))
            lo, hi = model.bounds()
            for j in free:
                names.append(f"{cam.name}.{model.params[j]}")
                self.lower.append(float(lo[j]))
                self.upper.append(float(hi[j]))
        return names

    def _pose_columns(self, names: list[str]) -> None:
        """6 unbounded columns per non-constant global pose after ``names`` (``pose_offset``, -1
        for a constant pose)."""
        self.pose_offset: list[int] = []
        for pose in self.problem.poses:
            if pose.constant:
                self.pose_offset.append(-1)
                continue
            self.pose_offset.append(len(names))
            names += [f"pose:{pose.name}.{c}" for c in POSE_COMPONENTS]
            self.lower += [-np.inf] * 6
            self.upper += [np.inf] * 6

    def _free_frames(self, counts: list[np.ndarray]) -> None:
        """Per sequence its DoF and the frames seen by enough usable points (``seq_dof``,
        ``seq_free``, ``seq_bindex``, ``seq_nfree``, ``dropped_frames``, ``n_board``)."""
        self.seq_dof: list[int] = []
        self.seq_free: list[np.ndarray] = []
        self.seq_bindex: list[np.ndarray] = []
        self.dropped_frames: list[np.ndarray] = []
        for s, seq in enumerate(self.problem.sequences):
            dof = 0 if seq.constant else (3 if seq.planar_z is not None else 6)
            self.seq_dof.append(dof)
            if dof == 0:
                fmask = np.zeros(len(seq.T), dtype=bool)
                dropped = np.zeros(0, dtype=np.int64)
            else:
                fmask = counts[s] >= MIN_POINTS[dof]
                dropped = np.flatnonzero((counts[s] > 0) & ~fmask)
                if len(dropped):
                    log.warning("sequence %s: %d frames seen by fewer than %d points are not used",
                                seq.name, len(dropped), MIN_POINTS[dof])
            self.seq_free.append(fmask)
            bindex = np.full(len(seq.T), -1, dtype=np.int64)
            bindex[fmask] = np.arange(int(fmask.sum()))
            self.seq_bindex.append(bindex)
            self.dropped_frames.append(dropped)
        self.seq_nfree = [int(f.sum()) for f in self.seq_free]
        self.n_board = sum(k * d for k, d in zip(self.seq_nfree, self.seq_dof, strict=True))

    def _chain_columns(self, blk: ObsBlock) -> tuple[np.ndarray, list[int]]:
        """A block's global columns (its camera's free intrinsics, then 6 per non-constant pose of
        its chain, in first-appearance order) and the offset of each chain link's in them (-1)."""
        gcols = list(self.cam_offset[blk.camera] + np.arange(len(self.cam_free[blk.camera])))
        link_cols: list[int] = []
        seen: dict[int, int] = {}
        for link in blk.chain:
            if link.kind == "pose" and self.pose_offset[link.index] >= 0:
                if link.index not in seen:
                    seen[link.index] = len(gcols)
                    gcols += list(self.pose_offset[link.index] + np.arange(6))
                link_cols.append(seen[link.index])
            else:
                link_cols.append(-1)
        return np.array(gcols, dtype=np.int64), link_cols

    def _block_index(self, blk: ObsBlock, ok: np.ndarray) -> BlockIndex:
        """The :class:`BlockIndex` of one block whose usable observations are ``ok``."""
        frame = np.asarray(blk.frame, dtype=np.int64)
        dof = self.seq_dof[blk.seq]
        bidx = self.seq_bindex[blk.seq][frame]
        used = ok.copy()
        if dof:
            used &= bidx >= 0
        gcols, link_cols = self._chain_columns(blk)
        kidx = np.zeros(0, dtype=np.int64)
        if dof:
            kidx = np.unique(bidx[used])
        X = np.where(used[:, None], np.asarray(blk.X, dtype=float), 0.0)
        uv = np.where(used[:, None], np.asarray(blk.uv, dtype=float), 0.0)
        inv_s = np.where(used, 1.0 / np.where(used, np.asarray(blk.sigma, dtype=float), 1.0), 0.0)
        return BlockIndex(used, gcols, self.cam_free[blk.camera],
                          link_cols, np.where(used, bidx, -1), kidx, X, uv, inv_s)

    # ------------------------------------------------------------------ checks
    def _validate(self) -> None:
        p = self.problem
        for i, (cam, model) in enumerate(zip(p.cameras, self.models, strict=True)):
            if np.shape(cam.values) != (model.n_params,) or np.shape(cam.fixed) != (model.n_params,):
                raise ValueError(f"camera {i} ({cam.name}): values/fixed must have "
                                 f"{model.n_params} entries for model {cam.model}")
        for i, blk in enumerate(p.blocks):
            where = f"block {i} (camera {blk.camera})"
            if not 0 <= blk.camera < len(p.cameras):
                raise ValueError(f"{where}: camera index out of range")
            if not 0 <= blk.seq < len(p.sequences):
                raise ValueError(f"{where}: sequence index out of range")
            seqs = [lk for lk in blk.chain if lk.kind == "seq"]
            if len(seqs) != 1:
                raise ValueError(f"{where}: the chain needs exactly one sequence link, has {len(seqs)}")
            for lk in blk.chain:
                if lk.kind == "pose" and not 0 <= lk.index < len(p.poses):
                    raise ValueError(f"{where}: pose index {lk.index} out of range")
                if lk.kind not in ("pose", "seq"):
                    raise ValueError(f"{where}: unknown link kind {lk.kind!r}")
            m = len(blk.frame)
            if (np.shape(blk.X) != (m, 3) or np.shape(blk.uv) != (m, 2)
                    or np.shape(blk.sigma) != (m,) or np.shape(blk.point) != (m,)):
                raise ValueError(f"{where}: frame/point/X/uv/sigma shapes disagree")
            if m and (np.min(blk.frame) < 0 or np.max(blk.frame) >= len(p.sequences[blk.seq].T)):
                raise ValueError(f"{where}: frame index out of range of sequence "
                                 f"{p.sequences[blk.seq].name}")

    # ------------------------------------------------------------------ state
    def initial_state(self) -> State:
        """Copy of the problem's values, planar sequences put on their plane."""
        p = self.problem
        st = State([np.asarray(c.values, dtype=float).copy() for c in p.cameras],
                   [np.asarray(q.T, dtype=float).copy() for q in p.poses],
                   [np.asarray(s.T, dtype=float).copy() for s in p.sequences])
        for s, seq in enumerate(p.sequences):
            if seq.planar_z is not None:
                st.seqT[s][:, 2, 3] = seq.planar_z
        for c, model in enumerate(self.models):
            lo, hi = model.bounds()
            st.values[c] = np.clip(st.values[c], lo, hi)
        return st

    def retract(self, st: State, dg: np.ndarray, db: list[np.ndarray | None]) -> State:
        """New state from a step: ``dg`` (n_global,) and per sequence ``db[s]`` (K_free, dof)."""
        new = st.copy()
        for c, free in enumerate(self.cam_free):
            if len(free):
                o = self.cam_offset[c]
                v = new.values[c]
                v[free] += dg[o:o + len(free)]
                lo, hi = self.cam_bounds[c]
                new.values[c] = np.clip(v, lo, hi)
        free_poses = [(i, o) for i, o in enumerate(self.pose_offset) if o >= 0]
        if free_poses:
            cols = np.array([o for _, o in free_poses])[:, None] + np.arange(6)
            d6 = dg[cols]                                                       # (P, 6)
            Rd = rotvec_to_matrix(d6[:, 3:])                                    # (P, 3, 3)
            for k, (i, _) in enumerate(free_poses):
                T = new.T[i]
                T[:3, 3] += d6[k, :3]
                T[:3, :3] = Rd[k] @ T[:3, :3]
        for s, d in enumerate(db):
            if d is None or not self.seq_dof[s]:
                continue
            T = new.seqT[s]
            free = self.seq_free[s]
            d6 = np.zeros((len(d), 6))
            if self.seq_dof[s] == 3:
                d6[:, PLANAR_COLUMNS] = d
            else:
                d6[:] = d
            T[free, :3, 3] += d6[:, :3]
            T[free, :3, :3] = rotvec_to_matrix(d6[:, 3:]) @ T[free, :3, :3]
        return new

    def write_back(self, st: State) -> None:
        """Copy the state's values into the problem (in place)."""
        p = self.problem
        for c, cam in enumerate(p.cameras):
            cam.values = st.values[c].copy()
        for i, pose in enumerate(p.poses):
            pose.T = st.T[i].copy()
        for s, seq in enumerate(p.sequences):
            seq.T = st.seqT[s].copy()
