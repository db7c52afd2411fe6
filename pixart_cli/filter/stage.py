"""``pixart filter``: from the raw point stream of a capture to averaged LED blinks.

Per camera, the frames of one sample (same camera, same ``t_s``; one of the two frames may be
missing) are put back together into up to four points. Blobs are followed from sample to sample by
position, never by slot: between two samples of a camera (``g`` samples apart, ``g = 1`` first, then
gaps of up to ``max_gap_samples``), a point is linked to the point of the later sample that is its
mutual nearest neighbour within ``gate_px``. Each point has at most one predecessor and one
successor, so links form chains (tracks). A track that lasts about ``on_s`` is a blink; the others are
counted by reason:

``jump``      one isolated sample (a glitch): it never breaks a lit LED's track, since the gap it
              leaves is bridged;
``short``     fewer than ``min_samples`` samples;
``long``      on for longer than ``max_samples`` samples (sunlight, reflections, static blobs);
``drift``     the position moves with time (board still moving): joint F-test of the two slopes;
``stuck_axis`` blinks of a camera whose x or y stays the same across consecutive blinks.

Frames without any point are counted and skipped (they add nothing to a track; the time gate of
the links handles the samples they stand for). The capture is streamed: frames are processed in
batches, and only the frames of the last sample period (their sibling frame may come later), the
samples of the last ``max_gap_samples + 0.5`` periods with their link state and the points of the
tracks still open are carried from batch to batch (a track longer than ``max_samples`` keeps no
points), so memory does not grow with the capture length.

Array conventions: ``pos`` is (rows, 4, 2) pixel coordinates (x right, y down, px) per point slot,
NaN when absent; rows are samples with at least one point, sorted by camera then time; a node
index is ``row * 4 + slot``.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pixart_cli import io, progress
from pixart_cli.errors import InvalidInput
from pixart_cli.filter.components import connected_components
from pixart_cli.filter.empty import warn_empty
from pixart_cli.filter.params import REASONS, FilterParams, params_from_options, session_mount  # noqa: F401
from pixart_cli.formats.capture import CaptureStatus, iter_capture
from pixart_cli.models.base import InputFile
from pixart_cli.models.blinks import BlinkRecord, Blinks, FilterCameraSummary, TimingOnly
from pixart_cli.models.rig import Rig

log = logging.getLogger(__name__)

"""Rejection reasons, in the order they are reported."""

_RAYLEIGH_MEDIAN = math.sqrt(2.0 * math.log(2.0))  # median of |N2(0, I)|






@dataclass
class _Frames:
    """Columns of a batch of camera frames (numpy, one entry per frame)."""

    cam: np.ndarray  # (n,) int64 camera id
    t: np.ndarray  # (n,) float64 s
    slot: np.ndarray  # (n,) int64, 0 or 2
    pts: np.ndarray  # (n, 2, 2) float64 px, NaN absent: [point a|b, x|y]

    @staticmethod
    def empty() -> _Frames:
        return _Frames(np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64),
                       np.zeros((0, 2, 2)))

    def __len__(self) -> int:
        return len(self.t)

    def take(self, idx: np.ndarray) -> _Frames:
        return _Frames(self.cam[idx], self.t[idx], self.slot[idx], self.pts[idx])

    @staticmethod
    def concat(parts: list[_Frames]) -> _Frames:
        parts = [p for p in parts if len(p)]
        if not parts:
            return _Frames.empty()
        if len(parts) == 1:
            return parts[0]
        return _Frames(np.concatenate([p.cam for p in parts]), np.concatenate([p.t for p in parts]),
                       np.concatenate([p.slot for p in parts]),
                       np.concatenate([p.pts for p in parts]))


@dataclass
class _Rows:
    """Reassembled samples, sorted by camera then time, with the per-point tracking state."""

    cam: np.ndarray  # (R,) int64
    t: np.ndarray  # (R,) float64 s
    pos: np.ndarray  # (R, 4, 2) px, NaN absent
    tid: np.ndarray  # (R, 4) int64 track id, -1 none
    has_pred: np.ndarray  # (R, 4) bool
    has_succ: np.ndarray  # (R, 4) bool
    new: np.ndarray  # (R,) bool: row first seen in this batch

    @staticmethod
    def empty() -> _Rows:
        return _Rows(np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 4, 2)),
                     np.zeros((0, 4), np.int64), np.zeros((0, 4), bool), np.zeros((0, 4), bool),
                     np.zeros(0, bool))

    def take(self, idx: np.ndarray) -> _Rows:
        return _Rows(self.cam[idx], self.t[idx], self.pos[idx], self.tid[idx], self.has_pred[idx],
                     self.has_succ[idx], self.new[idx])


def _numbers(values: list[Any], name: str, seq: Any, where: str) -> np.ndarray:
    """A dense numeric column (null -> NaN), checked to hold numbers."""
    arr = np.array(values)
    if arr.dtype.kind not in "iuf":
        try:
            arr = np.array(values, dtype=float)
        except (TypeError, ValueError):
            raise InvalidInput(f"{where}: chunk {seq}: {name}: expected numbers or null") from None
    return arr


def _points(xs: list[Any], ys: list[Any], name: str, seq: Any, where: str) -> np.ndarray:
    """(n, 2) px of one point column pair, NaN where absent. Most entries are null, so only the
    present ones are converted."""
    out = np.full((len(xs), 2), np.nan)
    idx = [i for i, x in enumerate(xs) if x is not None]
    if idx:
        try:
            out[idx, 0] = [xs[i] for i in idx]
            out[idx, 1] = [np.nan if ys[i] is None else ys[i] for i in idx]
        except (TypeError, ValueError):
            raise InvalidInput(f"{where}: chunk {seq}: {name}: expected numbers or null") from None
    return out


def _chunk_frames(chunk: dict[str, list[Any]], cams: np.ndarray, where: str,
                  counts: Counter[str], cam_frames: Counter[int]) -> tuple[_Frames, float]:
    """Numpy frames of one capture chunk that carry a point, of rig cameras, slot 0 or 2 (frames
    without a point add nothing to any track), and the latest frame time of the chunk."""
    seq: Any = chunk.get("seq", -1)
    cam = _numbers(chunk["camera_id"], "camera_id", seq, where).astype(float)
    slot = _numbers(chunk["slot"], "slot", seq, where)
    t = _numbers(chunk["t_s"], "t_s", seq, where).astype(float)
    known = np.isfinite(cam) & np.isfinite(t)
    in_rig = known & np.isin(np.where(known, cam, -1), cams)
    ok = in_rig & ((slot == 0) | (slot == 2))
    counts["not_camera"] += int((~np.isfinite(cam)).sum())
    counts["unknown_camera"] += int((known & ~in_rig).sum())
    counts["bad_slot"] += int((in_rig & ~ok).sum())
    uc, nc = np.unique(cam[ok], return_counts=True)
    for c, k in zip(uc.astype(np.int64).tolist(), nc.tolist(), strict=True):
        cam_frames[c] += k
    t_max = float(t[known].max()) if known.any() else -math.inf
    pts = np.stack([_points(chunk["xa"], chunk["ya"], "xa", seq, where),
                    _points(chunk["xb"], chunk["yb"], "xb", seq, where)], axis=1)
    ok &= np.isfinite(pts[:, :, 0]).any(axis=1)
    return _Frames(cam[ok].astype(np.int64), t[ok], slot[ok].astype(np.int64), pts[ok]), t_max


@dataclass
class _Track:
    """An open track that grew longer than a blink: only counted, its points are dropped."""

    cam: int
    t_first: float
    n: int


@dataclass
class _State:
    """Everything the filter carries from one batch to the next."""

    params: FilterParams
    rate_hz: float
    held: _Frames = field(default_factory=_Frames.empty)
    tail: _Rows = field(default_factory=_Rows.empty)
    last_t: dict[int, float] = field(default_factory=dict)
    samples: Counter[int] = field(default_factory=Counter)
    cam_frames: Counter[int] = field(default_factory=Counter)
    cutoff: float = -math.inf  # frames at or after this time wait for the next batch, s
    # points of open tracks: tid, cam, t, x, y, slot
    buf: dict[str, np.ndarray] = field(default_factory=dict)
    long: dict[int, _Track] = field(default_factory=dict)
    next_tid: int = 0
    rejected: dict[int, Counter[str]] = field(default_factory=dict)
    blinks: list[BlinkRecord] = field(default_factory=list)
    timing_only: list[TimingOnly] = field(default_factory=list)
    frame_counts: Counter[str] = field(default_factory=Counter)

    def __post_init__(self) -> None:
        self.buf = {k: np.zeros(0, dt) for k, dt in
                    (("tid", np.int64), ("cam", np.int64), ("t", float), ("x", float),
                     ("y", float), ("slot", np.int64))}

    def reject(self, cam: int, reason: str, n: int = 1) -> None:
        self.rejected.setdefault(cam, Counter())[reason] += n


def _reassemble(frames: _Frames, state: _State, t_max: float, final: bool) -> _Rows:
    """Samples of a batch of frames (sorted by camera, time). Unless ``final``, frames of the last
    sample period before ``t_max`` (the batch's latest frame time) are held for the next batch,
    since the other frame of their sample may not have arrived yet."""
    frames = _Frames.concat([state.held, frames])
    state.held = _Frames.empty()
    if not final:
        state.cutoff = t_max - 1.0 / state.rate_hz
        hold = frames.t >= state.cutoff
        if hold.any():
            state.held = frames.take(np.nonzero(hold)[0])
            frames = frames.take(np.nonzero(~hold)[0])
    if not len(frames):
        return _Rows.empty()
    order = np.lexsort((frames.t, frames.cam))
    frames = frames.take(order)
    ucam = np.unique(frames.cam)
    last = np.array([state.last_t.get(int(c), -np.inf) for c in ucam.tolist()])
    late = frames.t <= last[np.searchsorted(ucam, frames.cam)]
    if late.any():
        state.frame_counts["late"] += int(late.sum())
        frames = frames.take(np.nonzero(~late)[0])
    n = len(frames)
    if n == 0:
        return _Rows.empty()
    start = np.ones(n, bool)
    start[1:] = (frames.cam[1:] != frames.cam[:-1]) | (frames.t[1:] != frames.t[:-1])
    row = np.cumsum(start) - 1
    n_rows = int(row[-1]) + 1
    first = np.nonzero(start)[0]
    pos = np.full((n_rows, 4, 2), np.nan)
    pos[row, frames.slot] = frames.pts[:, 0]
    pos[row, frames.slot + 1] = frames.pts[:, 1]
    cam, t = frames.cam[first], frames.t[first]
    cam_end = np.nonzero(np.r_[frames.cam[1:] != frames.cam[:-1], True])[0]
    for c, tl in zip(frames.cam[cam_end].tolist(), frames.t[cam_end].tolist(), strict=True):
        state.last_t[c] = max(tl, state.last_t.get(c, -np.inf))
    uc, nc = np.unique(cam, return_counts=True)
    for c, k in zip(uc.tolist(), nc.tolist(), strict=True):
        state.samples[c] += k
    return _Rows(cam, t, pos, np.full((n_rows, 4), -1, np.int64), np.zeros((n_rows, 4), bool),
                 np.zeros((n_rows, 4), bool), np.ones(n_rows, bool))


def _link(rows: _Rows, p: FilterParams, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Mutual-nearest-neighbour links between samples of a camera, 1 then 2 ... g samples apart.

    Updates ``has_pred``/``has_succ``; returns (source nodes, target nodes). Targets are always in
    new rows (links between carried rows were made in an earlier batch)."""
    present = np.isfinite(rows.pos[:, :, 0]) & np.isfinite(rows.pos[:, :, 1])
    any_pt = present.any(axis=1)
    n = len(rows.t)
    t_max = (p.max_gap_samples + 0.5) / rate_hz
    src: list[np.ndarray] = []
    dst: list[np.ndarray] = []
    for g in range(1, p.max_gap_samples + 1):
        if n <= g:
            break
        r = np.nonzero(any_pt[:-g] & any_pt[g:] & rows.new[g:] & (rows.cam[:-g] == rows.cam[g:])
                       & (rows.t[g:] - rows.t[:-g] <= t_max))[0]
        if not r.size:
            continue
        s_ok = present[r] & ~rows.has_succ[r]
        d_ok = present[r + g] & ~rows.has_pred[r + g]
        diff = rows.pos[r][:, :, None, :] - rows.pos[r + g][:, None, :, :]
        dist = np.hypot(diff[..., 0], diff[..., 1])
        valid = s_ok[:, :, None] & d_ok[:, None, :] & (np.nan_to_num(dist, nan=np.inf) <= p.gate_px)
        dist = np.where(valid, dist, np.inf)
        best_j = dist.argmin(axis=2)
        best_i = dist.argmin(axis=1)
        m, i = np.nonzero(np.isfinite(dist.min(axis=2)))
        j = best_j[m, i]
        mutual = best_i[m, j] == i
        m, i, j = m[mutual], i[mutual], j[mutual]
        rs = r[m]
        rows.has_succ[rs, i] = True
        rows.has_pred[rs + g, j] = True
        src.append(rs * 4 + i)
        dst.append((rs + g) * 4 + j)
    if not src:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(src), np.concatenate(dst)


def _label(rows: _Rows, src: np.ndarray, dst: np.ndarray, state: _State) -> None:
    """Give every present point a track id: carried points keep theirs, linked points inherit it."""
    n_nodes = rows.tid.size
    if n_nodes == 0:
        return
    n_comp, comp = connected_components(n_nodes, src, dst)
    flat_tid = rows.tid.reshape(-1)
    present = (np.isfinite(rows.pos[:, :, 0]) & np.isfinite(rows.pos[:, :, 1])).reshape(-1)
    comp_tid = np.full(n_comp, -1, np.int64)
    np.maximum.at(comp_tid, comp[present], flat_tid[present])
    fresh = np.zeros(n_comp, bool)
    fresh[comp[present]] = True
    fresh &= comp_tid < 0
    comp_tid[fresh] = state.next_tid + np.arange(int(fresh.sum()))
    state.next_tid += int(fresh.sum())
    flat_tid[present] = comp_tid[comp[present]]
    rows.tid = flat_tid.reshape(rows.tid.shape)


def _append_points(rows: _Rows, state: _State) -> None:
    """Add the new rows' points to the open-track buffer; drop points of over-long tracks."""
    present = np.isfinite(rows.pos[:, :, 0]) & np.isfinite(rows.pos[:, :, 1]) & rows.new[:, None]
    r, s = np.nonzero(present)
    new = {"tid": rows.tid[r, s], "cam": rows.cam[r], "t": rows.t[r], "x": rows.pos[r, s, 0],
           "y": rows.pos[r, s, 1], "slot": s.astype(np.int64)}
    buf = {k: np.concatenate([state.buf[k], new[k]]) for k in state.buf}
    if not len(buf["tid"]):
        state.buf = buf
        return
    tids, first, counts = np.unique(buf["tid"], return_index=True, return_counts=True)
    is_long = counts > state.params.max_n
    is_long |= np.isin(tids, np.fromiter(state.long, np.int64, len(state.long)))
    if is_long.any():
        for tid, i0, k in zip(tids[is_long].tolist(), first[is_long].tolist(),
                              counts[is_long].tolist(), strict=True):
            tr = state.long.get(tid)
            if tr is None:
                state.long[tid] = _Track(int(buf["cam"][i0]), float(buf["t"][i0]), k)
            else:
                tr.n += k
        keep = ~np.isin(buf["tid"], tids[is_long])
        buf = {k: v[keep] for k, v in buf.items()}
    state.buf = buf


def _close(state: _State, open_tids: np.ndarray) -> None:
    """Finish every track not in ``open_tids``: classify it and record a blink or a rejection."""
    p = state.params
    still_open = set(open_tids.tolist())
    for tid in [t for t in state.long if t not in still_open]:
        state.reject(state.long.pop(tid).cam, "long")
    buf = state.buf
    if not len(buf["tid"]):
        return
    closing = ~np.isin(buf["tid"], open_tids)
    if not closing.any():
        return
    sel = {k: v[closing] for k, v in buf.items()}
    state.buf = {k: v[~closing] for k, v in buf.items()}
    order = np.lexsort((sel["t"], sel["tid"]))
    sel = {k: v[order] for k, v in sel.items()}
    tids, first, counts = np.unique(sel["tid"], return_index=True, return_counts=True)
    cams = sel["cam"][first]
    for reason, mask in (("jump", counts == 1), ("short", (counts > 1) & (counts < p.min_n))):
        uc, nc = np.unique(cams[mask], return_counts=True)
        for c, k in zip(uc.tolist(), nc.tolist(), strict=True):
            state.reject(c, reason, k)
    for i in np.nonzero(counts >= p.min_n)[0].tolist():
        a, b = int(first[i]), int(first[i] + counts[i])
        rec, reason = blink_stats(int(cams[i]), sel["t"][a:b], sel["x"][a:b], sel["y"][a:b],
                                  sel["slot"][a:b], p, state.rate_hz)
        if rec is None:
            state.reject(int(cams[i]), reason)
            if reason == "drift":
                state.timing_only.append(TimingOnly(camera_id=int(cams[i]),
                                                    t_start_s=float(sel["t"][a]),
                                                    t_end_s=float(sel["t"][b - 1]), reason=reason))
        else:
            state.blinks.append(rec)


def blink_stats(cam: int, t: np.ndarray, x: np.ndarray, y: np.ndarray, slot: np.ndarray,
                p: FilterParams, rate_hz: float) -> tuple[BlinkRecord | None, str]:
    """Robust mean, spread, standard error and drift test of one track's samples.

    ``t`` (n,) s, ``x``/``y`` (n,) px. Outliers are dropped jointly in 2-D: samples farther from the
    per-coordinate median than ``outlier_sigma`` robust sigmas (sigma from the median distance, a
    Rayleigh median) or ``outlier_floor_px``. Returns (record, "") or (None, reason)."""
    tl, xl, yl = t.tolist(), x.tolist(), y.tolist()
    n_all = len(tl)
    if n_all > p.max_n or tl[-1] - tl[0] > (p.max_n + 0.5) / rate_hz:
        return None, "long"
    # plain Python: a blink has ~10 samples, where numpy's per-call overhead dominates
    mx, my = _median(xl), _median(yl)
    d = [math.hypot(a - mx, b - my) for a, b in zip(xl, yl, strict=True)]
    limit = max(p.outlier_sigma * _median(d) / _RAYLEIGH_MEDIAN, p.outlier_floor_px)
    keep = [i for i in range(n_all) if d[i] <= limit]
    n = len(keep)
    if n < p.min_n:
        return None, "short"
    tk, xk, yk = [tl[i] for i in keep], [xl[i] for i in keep], [yl[i] for i in keep]
    u, v, tm = sum(xk) / n, sum(yk) / n, sum(tk) / n
    dx, dy, tc = [a - u for a in xk], [b - v for b in yk], [c - tm for c in tk]
    ssx, ssy = sum(a * a for a in dx), sum(b * b for b in dy)
    ss = ssx + ssy
    spread = math.sqrt(ss / (2 * (n - 1)))
    sxx = sum(c * c for c in tc)
    drift = 0.0
    if sxx > 0 and n > 2:
        bx = sum(c * a for c, a in zip(tc, dx, strict=True)) / sxx
        by = sum(c * b for c, b in zip(tc, dy, strict=True)) / sxx
        explained = (bx * bx + by * by) * sxx
        # residual variance after both slopes, at least the rounding variance: coordinates are
        # integers, and a few steps between two integers otherwise look like a trend
        s2 = max(max(ss - explained, 0.0) / (2 * (n - 2)), p.quantum_px**2 / 12.0)
        drift = math.hypot(bx, by) * (tk[-1] - tk[0])
        f_stat = (explained / 2) / s2 if s2 > 0 else (math.inf if explained > 0 else 0.0)
        if f_stat > p.drift_f and drift > p.drift_min_px:
            return None, "drift"
    stderr = max(spread / math.sqrt(n), p.min_stderr_px)
    slots = slot.tolist()
    slot_mode = Counter(slots[i] for i in keep).most_common(1)[0][0]
    return BlinkRecord(camera_id=cam, t_start_s=tl[0], t_end_s=tl[-1], n_samples=n, u=u, v=v,
                       spread_px=spread, stderr_px=stderr, slot=int(slot_mode),
                       n_outliers=n_all - n, drift_px=drift,
                       spread_xy_px=[math.sqrt(ssx / (n - 1)), math.sqrt(ssy / (n - 1))]), ""


def _median(values: list[float]) -> float:
    s = sorted(values)
    k = len(s) // 2
    return s[k] if len(s) % 2 else 0.5 * (s[k - 1] + s[k])


def _process(rows_new: _Rows, state: _State, final: bool) -> None:
    """Link a batch's samples to the carried tail, label tracks, close those that ended."""
    p = state.params
    rows = _Rows(*(np.concatenate([getattr(state.tail, f), getattr(rows_new, f)])
                   for f in ("cam", "t", "pos", "tid", "has_pred", "has_succ", "new")))
    if len(rows.t):
        order = np.lexsort((rows.t, rows.cam))
        rows = rows.take(order)
        src, dst = _link(rows, p, state.rate_hz)
        _label(rows, src, dst, state)
        _append_points(rows, state)
    if final:
        state.tail = _Rows.empty()
        _close(state, np.zeros(0, np.int64))
        return
    # a point can still gain a successor if a future row (t >= cutoff) is within the link window
    in_tail = rows.t >= state.cutoff - (p.max_gap_samples + 0.5) / state.rate_hz
    tail = rows.take(np.nonzero(in_tail)[0])
    tail.new = np.zeros(len(tail.t), bool)
    state.tail = tail
    open_tids = np.unique(tail.tid[tail.tid >= 0])
    _close(state, open_tids)


def _stuck_axes(state: _State) -> tuple[dict[int, str], set[int]]:
    """Runs of at least ``stuck_min_blinks`` consecutive blinks of a camera whose x (or y) stays
    within ``stuck_px`` and does not vary at all within each blink: noisy LEDs are never like that
    (four blinks in a row on one integer, sample noise 0.4 px: < 1e-4), a stuck axis always is.

    Returns (camera -> axis for cameras with such a run, indices into ``state.blinks`` in a run)."""
    p = state.params
    by_cam: dict[int, list[int]] = {}
    for i, b in enumerate(state.blinks):
        by_cam.setdefault(b.camera_id, []).append(i)
    stuck: dict[int, str] = {}
    bad: set[int] = set()
    for cam, idx in by_cam.items():
        idx.sort(key=lambda i: state.blinks[i].t_start_s)
        for axis in ("x", "y"):
            k = 0 if axis == "x" else 1
            vals = [state.blinks[i].u if axis == "x" else state.blinks[i].v for i in idx]
            flat = [(state.blinks[i].spread_xy_px or [1.0, 1.0])[k] <= 1e-9 for i in idx]
            i = 0
            while i < len(vals):
                j = i + 1
                while (flat[i] and j < len(vals) and flat[j]
                       and abs(vals[j] - vals[i]) <= p.stuck_px):
                    j += 1
                if j - i >= p.stuck_min_blinks:
                    stuck.setdefault(cam, axis)
                    bad.update(idx[i:j])
                i = j
    return stuck, bad


def _pool_spread(blinks: list[BlinkRecord], p: FilterParams) -> list[BlinkRecord]:
    """Standard errors from each blink's spread shrunk toward its camera's median spread.

    A 10-sample blink estimates its spread with only 2 * (10 - 1) degrees of freedom, so its own
    standard error is itself uncertain by ~17 %; noise is mostly a property of the camera, so the
    camera's median variance is added with weight ``spread_prior_dof`` (still the observed spread,
    never an assumed noise level)."""
    if p.spread_prior_dof <= 0 or not blinks:
        return blinks
    by_cam: dict[int, list[float]] = {}
    for b in blinks:
        by_cam.setdefault(b.camera_id, []).append(b.spread_px**2)
    typical = {c: float(np.median(v)) for c, v in by_cam.items()}
    bias = {c: _rounding_bias(v, p.quantum_px) for c, v in typical.items()}
    out = []
    for b in blinks:
        dof = 2.0 * (b.n_samples - 1)
        var = (dof * b.spread_px**2 + p.spread_prior_dof * typical[b.camera_id]) / (
            dof + p.spread_prior_dof)
        se = max(math.sqrt(var / b.n_samples + bias[b.camera_id] ** 2), p.min_stderr_px)
        out.append(b.model_copy(update={"stderr_px": se}))
    return out


def _rounding_bias(observed_var: float, q: float) -> float:
    """Standard deviation of the error of a mean of rounded coordinates that averaging leaves.

    Rounding to a step ``q`` adds ~q^2/12 of variance when the noise ``sigma`` before rounding is
    large, and a bias of the mean of up to q/2 when it is small: its first harmonic has amplitude
    (q/pi) exp(-2 pi^2 sigma^2 / q^2). ``sigma^2`` is estimated (low, so conservatively) as the
    observed variance minus q^2/12, and the bias sd is bounded by that of a uniform q/2 error."""
    if q <= 0:
        return 0.0
    sigma2 = max(observed_var - q * q / 12.0, 0.0)
    return q / math.sqrt(12.0) * math.exp(-2.0 * math.pi**2 * sigma2 / (q * q))


def run(capture_path: str, rig: Rig, params: FilterParams | None = None,
        session: str | None = None, *, mount: str | None = None,
        board_height_m: float | None = None) -> Blinks:
    """Filter a capture file into blinks (streamed chunk by chunk; see the module docstring).
    ``mount`` / ``board_height_m`` label the session (``params.session_mount``).

    Raises InvalidInput for an unreadable capture or one with no frames of the rig's cameras.
    """
    p = (params or FilterParams()).resolved(rig)
    state = _State(params=p, rate_hz=rig.sample_rate_hz)
    cams = np.array(sorted(c.camera_id for c in rig.cameras))
    where = io.display_name(capture_path)
    status = CaptureStatus()
    pending: list[_Frames] = []
    n_pending = 0
    t_max = -math.inf
    for chunk in progress.capture_chunks("filter", iter_capture(capture_path, status), status):
        frames, t_chunk = _chunk_frames(chunk, cams, where, state.frame_counts, state.cam_frames)
        t_max = max(t_max, t_chunk)
        pending.append(frames)
        n_pending += len(chunk["t_s"])
        if n_pending >= p.batch_frames:
            rows = _reassemble(_Frames.concat(pending), state, t_max, final=False)
            _process(rows, state, final=False)
            pending, n_pending = [], 0
    _process(_reassemble(_Frames.concat(pending), state, t_max, final=True), state, final=True)
    if not status.complete:
        log.warning("%s: %s", where, status.describe())
    if not state.cam_frames:
        raise InvalidInput(f"{where}: no frames of the rig's cameras "
                           f"({', '.join(str(c) for c in cams.tolist())}) in {status.frames} frames")
    stuck, stuck_blinks = _stuck_axes(state)
    blinks = []
    for i, b in enumerate(state.blinks):
        if i in stuck_blinks:
            state.reject(b.camera_id, "stuck_axis")
            state.timing_only.append(TimingOnly(camera_id=b.camera_id, t_start_s=b.t_start_s,
                                                t_end_s=b.t_end_s, reason="stuck_axis"))
        else:
            blinks.append(b)
    for cam, axis in stuck.items():
        log.warning("%s: camera %d: %s axis stuck, %d blinks rejected", where, cam, axis,
                    state.rejected[cam]["stuck_axis"])
    blinks = _pool_spread(blinks, p)
    blinks.sort(key=lambda b: (b.t_start_s, b.camera_id))
    state.timing_only.sort(key=lambda b: (b.t_start_s, b.camera_id))
    out = _result(state, blinks, stuck, rig, p, capture_path, session, status)
    out.mount, out.board_height_m = session_mount(status, rig, mount, board_height_m, where)
    warn_empty(out, rig, where)
    return out




def _result(state: _State, blinks: list[BlinkRecord], stuck: dict[int, str], rig: Rig,
            p: FilterParams, capture_path: str, session: str | None,
            status: CaptureStatus) -> Blinks:
    kept = Counter(b.camera_id for b in blinks)
    summaries = []
    total: Counter[str] = Counter()
    for cam in sorted(c.camera_id for c in rig.cameras):
        rej = state.rejected.get(cam, Counter())
        total.update(rej)
        summaries.append(FilterCameraSummary(
            camera_id=cam, blinks=kept.get(cam, 0),
            rejected={r: rej[r] for r in REASONS if rej.get(r)}, samples=state.samples.get(cam, 0),
            frames=state.cam_frames.get(cam, 0),
            stuck_axis=stuck.get(cam)))
    for name, k in state.frame_counts.items():
        if k:
            total[f"frames_{name}"] += k
    if session is None:
        session = "stdin" if capture_path == io.STDIO else Path(capture_path).name.split(".")[0]
    source = InputFile(**io.input_file(capture_path)) if capture_path != io.STDIO else None
    return Blinks(schema_version="pixart.blinks/1", session=session, source=source,
                  params=p.model_dump(), blinks=blinks, cameras=summaries,
                  rejected={r: total[r] for r in sorted(total, key=_reason_order) if total[r]},
                  timing_only=state.timing_only, frames=status.frames, capture_complete=status.complete,
                  rig_cameras={str(c.camera_id): c.name for c in rig.cameras})


def _reason_order(reason: str) -> tuple[int, str]:
    return (REASONS.index(reason) if reason in REASONS else len(REASONS), reason)
