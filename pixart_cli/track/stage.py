"""Stage ``track``: robot poses (JSON Lines) from a CAN log or a live bus, a rig and a calibration.

``replay(log_path, rig, calib, output)`` reads a log with the capture package's readers
(:func:`pixart_cli.capture.logs.iter_log`); ``live(interface, channel, rig, calib, output, ...)``
opens the bus with :func:`pixart_cli.capture.live.open_source` and handles every read as it comes.
Both decode frames into camera samples (the two frames of one camera with the same receive time),
back-project every blob onto the LED plane of the robots with the localize stage's
:func:`~pixart_cli.localize.stage.rays_of` and :func:`~pixart_cli.localize.stage.plane_hit`, and
hand the samples in time order to :class:`pixart_cli.track.tracker.Tracker`, whose pose lines are
written as they come (``-`` = stdout, flushed per batch; a file is written under a temporary name
and renamed when the run ends, so a reader never sees half a file).

Each blob's plane sigma is ``SIGMA_PX`` (pixel noise plus the sensor's integer rounding) times its
range over the camera's focal length, divided by the cosine of the ray's angle to the vertical.
"""

from __future__ import annotations

import logging
import math
import os
import queue
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np
import orjson

from pixart_cli import cameras, io, progress, protocol
from pixart_cli.capture.stage import Block, BusGone, log_blocks, open_bus
from pixart_cli.errors import InvalidInput, RuntimeFailure, UsageError
from pixart_cli.formats import output as output_rule
from pixart_cli.localize.stage import Observations, plane_hit, rays_of
from pixart_cli.models.result import Result
from pixart_cli.models.rig import Rig
from pixart_cli.track.tracker import Blob, Pose, Projector, Sample, Tracker

log = logging.getLogger(__name__)

__all__ = ["replay", "live", "TrackRun", "Pipeline", "SIGMA_PX"]

SIGMA_PX = 0.5
"""Pixel sigma of one blob: 0.4 px of noise and the 0.29 px of rounding to whole pixels."""


@dataclass
class TrackRun:
    """What a run did: counts, and (live) the latency of each line from its frame's arrival."""

    frames: int = 0
    samples: int = 0
    poses: int = 0
    per_robot: dict[str, int] = field(default_factory=dict)
    latency_s: list[float] = field(default_factory=list)
    batch_cpu_s: list[float] = field(default_factory=list)  # live: tracking CPU per read (this thread)
    wall_s: float = 0.0
    cpu_s: float = 0.0
    stop_reason: str = "end"
    tracker: dict[str, int] = field(default_factory=dict)


class Pipeline:
    """Frames in, pose lines out: grouping, back-projection and the tracker."""

    def __init__(self, rig: Rig, calib: Result, calib_name: str = "calibration") -> None:
        if not rig.robots:
            raise InvalidInput("rig: robots: the rig describes no robots to track (add a robots list)")
        self.calib = calib
        self.base_id = rig.can.base_id
        self.period_s = 1.0 / rig.sample_rate_hz
        self.absent_rule = rig.can.absent_rule
        index = {c.camera_id: i for i, c in enumerate(calib.cameras) if c.camera_id is not None}
        if not index:
            raise InvalidInput(f"{calib_name}: cameras: no camera has a camera_id to match the bus")
        top = max(index) + 1
        self.cam_of_id = np.full(top, -1, dtype=np.int64)
        for cid, i in index.items():
            self.cam_of_id[cid] = i
        self.focal = []
        projectors = []
        # each camera's calibration uncertainty relative to the rig, for gating only: two cameras
        # that disagree within their sigmas still see one robot (the update uses the noise alone:
        # a calibration error is a bias, not noise, and would only make the filter lag)
        self.cal_pos = np.zeros(len(calib.cameras))
        self.cal_rot = np.zeros(len(calib.cameras))
        for i, c in enumerate(calib.cameras):
            if c.relative_position_sigma_m:
                self.cal_pos[i] = math.hypot(*c.relative_position_sigma_m[:2])
            if c.relative_rotation_sigma_rad:
                self.cal_rot[i] = math.hypot(*c.relative_rotation_sigma_rad[:2])
        for c in calib.cameras:
            model = cameras.get(c.model)
            values = np.asarray(c.values, dtype=float)
            self.focal.append(float(model.pinhole(values)[0]))
            projectors.append(Projector(model, values, np.asarray(c.T_ref_cam, dtype=float),
                                        rig.image.width, rig.image.height))
        self.tracker = Tracker(list(rig.robots), [c.name for c in calib.cameras], projectors)
        self.heights = self.tracker.heights
        self.dropped: dict[str, int] = {}
        self.carry = Block.empty()

    def blocks(self, block: Block, final: bool = False, hold_last: bool = True) -> list[Pose]:
        """Handle a block of frames; with ``hold_last`` the frames at the block's last time wait for
        the next block (the second frame of their sample may be in it)."""
        if len(self.carry):
            block = Block.concat([self.carry, block])
            self.carry = Block.empty()
        if not len(block):
            return []
        if hold_last and not final:
            t_last = block.t_s.max()
            late = block.t_s >= t_last
            if late.all():
                self.carry = block
                return []
            self.carry = block.take(late)
            block = block.take(~late)
        return [p for s in self.samples(block) for p in self.tracker.sample(s)]

    def samples(self, block: Block) -> Iterable[Sample]:
        """Camera samples of a block in time order (frames of one camera at one time = one sample)."""
        cid, first_slot, ok = protocol.decode_ids(block.can_id, self.base_id, 2 * len(self.cam_of_id))
        ok &= block.dlc == 8
        if not ok.any():
            return []
        cid, first_slot = cid[ok], first_slot[ok]
        t = block.t_s[ok]
        xy = protocol.decode_payloads(block.data[ok]).reshape(-1, 2, 2)  # frame, point, (x, y)
        cam = self.cam_of_id[np.clip(cid, 0, len(self.cam_of_id) - 1)]
        cam[cid >= len(self.cam_of_id)] = -1
        keep = cam >= 0
        cam, first_slot, t, xy = cam[keep], first_slot[keep], t[keep], xy[keep]
        # stable: frames of one camera at one time stay in arrival order; a new sample starts at
        # each frame that does not continue the slots of the one before (0-1 then 2-3)
        order = np.lexsort((np.arange(len(t)), cam, t))
        cam, first_slot, t, xy = cam[order], first_slot[order], t[order], xy[order]
        n = len(t)
        if not n:
            return []
        new = np.ones(n, dtype=bool)
        new[1:] = (t[1:] != t[:-1]) | (cam[1:] != cam[:-1]) | (first_slot[1:] <= first_slot[:-1])
        gid = np.cumsum(new) - 1
        starts = np.flatnonzero(new)
        n_groups = len(starts)
        # several samples of one camera with one receive time (a live read that got a burst):
        # the last keeps the time, the earlier ones are spaced back by the sample period
        run_start = np.ones(n, dtype=bool)
        run_start[1:] = (t[1:] != t[:-1]) | (cam[1:] != cam[:-1])
        if not run_start[starts].all():
            g_run = (np.cumsum(run_start) - 1)[starts]
            rb = np.flatnonzero(np.r_[True, g_run[1:] != g_run[:-1]])  # first sample of each run
            run_last = np.r_[rb[1:], n_groups] - 1
            back = run_last[np.repeat(np.arange(len(rb)), np.diff(np.r_[rb, n_groups]))] - np.arange(n_groups)
            t = t - back[gid] * self.period_s
        has0 = np.zeros(n_groups, bool)
        has2 = np.zeros(n_groups, bool)
        has0[gid[first_slot == 0]] = True
        has2[gid[first_slot == 2]] = True
        # points
        absent = np.asarray(protocol.is_absent(xy[:, :, 0], xy[:, :, 1], self.absent_rule))
        fi, pi = np.nonzero(~absent)
        if not len(fi):
            return []
        uv = xy[fi, pi].astype(float)
        p_cam, p_t, p_gid = cam[fi], t[fi], gid[fi]
        p_slot = first_slot[fi] + pi
        obs = Observations(p_t, p_t, p_cam, uv, p_gid)
        c, d, valid = rays_of(self.calib, obs, self.dropped)
        hits: dict[float, np.ndarray] = {}
        sig: dict[float, np.ndarray] = {}
        f = np.asarray(self.focal)[p_cam]
        G = np.zeros(len(fi))
        for h in self.heights:
            P = np.full((len(fi), 2), np.nan)
            S = np.full(len(fi), np.nan)
            for i in np.flatnonzero(valid).tolist():
                X = plane_hit(c[i], d[i], h)
                if X is not None:
                    P[i] = X[:2]
                    rng = math.dist(X, c[i])
                    S[i] = SIGMA_PX * rng / f[i] / max(abs(d[i][2]), 0.2)
                    G[i] = max(G[i], math.hypot(self.cal_pos[p_cam[i]], rng * self.cal_rot[p_cam[i]]))
            hits[h], sig[h] = P, S
        out: list[Sample] = []
        bounds = np.flatnonzero(np.r_[True, p_gid[1:] != p_gid[:-1], True])
        for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True):
            g = int(p_gid[a])
            blobs = []
            for i in range(a, b):
                xyh = {h: hits[h][i] for h in self.heights if not math.isnan(hits[h][i][0])}
                if xyh:
                    blobs.append(Blob(slot=int(p_slot[i]), uv=(float(uv[i, 0]), float(uv[i, 1])), xy=xyh,
                                      sigma_m={h: float(sig[h][i]) for h in xyh}, gate_m=float(G[i])))
            if blobs:
                out.append(Sample(cam=int(p_cam[a]), t=float(p_t[a]), blobs=blobs,
                                  complete=bool(has0[g] and has2[g])))
        out.sort(key=lambda smp: smp.t)  # (stable; only bursts moved back in time)
        return out


class PoseWriter:
    """Pose lines to stdout (``-``, flushed per batch) or a file (temporary name, renamed on close)."""

    def __init__(self, output: str) -> None:
        self.output = output
        self.tmp: str | None = None
        kind, target = output_rule.target_of(output)   # one rule for outputs (formats/output.py)
        self.target = target
        if output == io.STDIO:
            self.fh: IO[bytes] = sys.stdout.buffer
        elif kind == "stream":   # a FIFO or device: streamed into, never replaced
            try:
                self.fh = open(target, "wb")  # noqa: SIM115 - closed in close()
            except OSError as exc:
                raise RuntimeFailure(f"{output}: cannot write: {exc.strerror or exc}") from None
        else:
            try:
                fd, self.tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp",
                                                dir=target.parent if str(target.parent) else ".")
            except OSError as exc:
                raise RuntimeFailure(f"{output}: cannot write: {exc.strerror or exc}") from None
            self.fh = os.fdopen(fd, "wb")
        self.lines = 0

    def write(self, poses: list[Pose]) -> None:
        if not poses:
            return
        try:
            self.fh.write(b"".join(orjson.dumps(p.as_dict()) + b"\n" for p in poses))
            self.fh.flush()
        except OSError as exc:
            raise RuntimeFailure(f"{io.output_name(self.output)}: write failed: {exc}") from None
        self.lines += len(poses)

    def close(self, keep: bool = True) -> None:
        if self.tmp is None:
            if self.output != io.STDIO and not self.fh.closed:
                try:
                    self.fh.close()
                except OSError as exc:
                    raise RuntimeFailure(f"{self.output}: cannot write: {exc.strerror or exc}") from None
            return
        try:
            self.fh.flush()
            os.fsync(self.fh.fileno())
            self.fh.close()
            if keep:
                os.replace(self.tmp, self.target)
            else:
                os.unlink(self.tmp)
        except OSError as exc:
            raise RuntimeFailure(f"{self.output}: cannot write: {exc.strerror or exc}") from None
        finally:
            self.tmp = None


def _count(run: TrackRun, poses: list[Pose]) -> None:
    run.poses += len(poses)
    for p in poses:
        run.per_robot[p.robot] = run.per_robot.get(p.robot, 0) + 1


def replay(log_path: str, rig: Rig, calib: Result, output: str, *, fmt: str | None = None,
           on_poses: Callable[[list[Pose]], None] | None = None) -> TrackRun:
    """Track the robots of a CAN log; pose lines to ``output``. Returns the run's counts."""
    pipe = Pipeline(rig, calib)
    run = TrackRun()
    t0, c0 = time.perf_counter(), time.process_time()
    writer = PoseWriter(output)
    ok = False
    try:
        t_first: list[float] = []

        def when(block: Block) -> str:   # the progress line's status: log time reached, poses
            if len(block) and not t_first:
                t_first.append(float(block.t_s[0]))
            reached = f"{float(block.t_s[-1]) - t_first[0]:.0f} s of log, " if len(block) else ""
            return f"{reached}{run.poses} poses"

        for block in progress.iterate("track", log_blocks(log_path, fmt), size=len, unit="frames",
                                      status=when):
            run.frames += len(block)
            poses = pipe.blocks(block)
            _count(run, poses)
            writer.write(poses)
            if on_poses is not None:
                on_poses(poses)
        poses = pipe.blocks(Block.empty(), final=True)
        _count(run, poses)
        writer.write(poses)
        ok = True
    finally:
        writer.close(keep=ok)
    run.wall_s, run.cpu_s = time.perf_counter() - t0, time.process_time() - c0
    run.tracker = dict(pipe.tracker.counts)
    return run


def live(interface: str, channel: str | None, rig: Rig, calib: Result, output: str, *,
         bitrate: int | None = None, duration_s: float | None = None, slcan_reader: str = "chunked",
         stop: threading.Event | None = None, bus_kwargs: dict[str, Any] | None = None,
         on_poses: Callable[[list[Pose]], None] | None = None) -> TrackRun:
    """Track the robots on a live bus until ``duration_s`` or ``stop``; every read is handled at
    once and its lines written and flushed (latency: a line's write time minus its frame's receive
    time, in ``TrackRun.latency_s``)."""
    pipe = Pipeline(rig, calib)
    stop = stop or threading.Event()
    source = open_bus(interface, channel, rig, bitrate=bitrate, slcan_reader=slcan_reader,
                      bus_kwargs=bus_kwargs)
    run = TrackRun()
    writer = PoseWriter(output)
    t0, c0 = time.perf_counter(), time.process_time()
    reads: queue.SimpleQueue[Any] = queue.SimpleQueue()
    halt = threading.Event()
    thread = _start_reader(source, reads, halt)
    ok = False
    try:
        while not stop.is_set():
            if duration_s is not None and time.perf_counter() - t0 >= duration_s:
                run.stop_reason = "duration"
                break
            items = _next_reads(reads)
            if items is None:
                continue
            _handle_reads(items, source, pipe, writer, run, on_poses, channel or interface)
        else:
            run.stop_reason = "signal"
        ok = True
    finally:
        halt.set()
        thread.join(timeout=2)
        source.close()
        writer.close(keep=True)
    run.wall_s, run.cpu_s = time.perf_counter() - t0, time.process_time() - c0
    run.tracker = dict(pipe.tracker.counts)
    if not ok:
        log.info("track: stopped by an error after %d lines", run.poses)
    return run


def _start_reader(source: Any, reads: queue.SimpleQueue[Any], halt: threading.Event) -> threading.Thread:
    """Read the port in its own thread (so tracking never delays it) until ``halt``: every raw read,
    or the :class:`BusGone` that ended it, goes to ``reads``."""
    pace = float(getattr(source, "min_interval_s", 0.0))

    def reader() -> None:
        last = 0.0
        while not halt.is_set():
            if pace:  # at most one read per min_interval_s (4 ms for slcan): a read is a batch
                wait = last + pace - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                last = time.monotonic()
            try:
                raw = source.read_raw(0.02)
            except BusGone as exc:
                reads.put(exc)
                return
            if raw is not None:
                reads.put(raw)

    thread = threading.Thread(target=reader, name="pixart-track-reader", daemon=True)
    thread.start()
    return thread


def _next_reads(reads: queue.SimpleQueue[Any]) -> list[Any] | None:
    """Everything queued by the reader (waiting up to 20 ms for the first item; None: nothing came)."""
    try:
        items = [reads.get(timeout=0.02)]
    except queue.Empty:
        return None
    while True:
        try:
            items.append(reads.get_nowait())
        except queue.Empty:
            return items


def _handle_reads(items: list[Any], source: Any, pipe: Pipeline, writer: PoseWriter, run: TrackRun,
                  on_poses: Callable[[list[Pose]], None] | None, bus_name: str) -> None:
    """Track one batch of reads at once: decode, track, write and flush the lines, count their
    latency and CPU; RuntimeFailure once the batch is handled if the reader lost the bus."""
    gone = [i for i in items if isinstance(i, BaseException)]
    items = [i for i in items if not isinstance(i, BaseException)]
    c_batch = time.thread_time()
    block = source.decode_many(items)[0] if items else Block.empty()
    run.frames += len(block)
    poses = pipe.blocks(block, hold_last=False)
    writer.write(poses)
    run.batch_cpu_s.append(time.thread_time() - c_batch)
    if poses:
        now = time.time()
        run.latency_s.extend(now - p.t_s for p in poses)
        _count(run, poses)
        if on_poses is not None:
            on_poses(poses)
    if gone:
        raise RuntimeFailure(f"{bus_name}: bus lost: {gone[0]}")


def check_inputs(rig: Rig, calib: Result, rig_name: str, calib_name: str) -> None:
    """UsageError/InvalidInput for a rig and calibration that cannot track together."""
    if not rig.robots:
        raise InvalidInput(f"{rig_name}: robots: no robots described (add a robots list to track)")
    ids = {c.camera_id for c in calib.cameras if c.camera_id is not None}
    if not ids:
        raise InvalidInput(f"{calib_name}: cameras: no camera has a camera_id to match the bus")
    if not ids & {c.camera_id for c in rig.cameras}:
        raise UsageError(f"{calib_name} and {rig_name} share no camera id")
