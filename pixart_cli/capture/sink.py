"""The common back end of every capture source: decode blocks of frames, count, write chunks.

Sources (the candump parser, python-can log readers, live buses, the chunked slcan reader) all hand
over a :class:`Block` of classical standard-id data frames as numpy columns plus a list of
:class:`Event` for everything that is not such a frame (garbage, remote, FD, error, extended id,
DROPCOUNT). :class:`Sink` decodes camera ids and points with :mod:`pixart_cli.protocol`, keeps the
counts and per-camera health (:mod:`pixart_cli.capture.health`) and writes chunks through
:class:`pixart_cli.formats.capture.CaptureWriter`.
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pixart_cli import protocol
from pixart_cli.capture.health import HealthTracker
from pixart_cli.errors import InvalidInput
from pixart_cli.formats.capture import CaptureWriter, ChunkArrays
from pixart_cli.models.capture import CaptureTrailer
from pixart_cli.models.rig import Rig

log = logging.getLogger(__name__)

MAX_LISTED = 10
"""How many malformed line numbers and problem texts the trailer lists."""

EVENT_KINDS = ("malformed", "remote", "fd", "error", "extended", "dropcount", "truncated")


@dataclass
class Block:
    """Classical, standard-id data frames in receive order (N frames).

    ``t_s`` (N,) float64 Unix s; ``can_id`` (N,) int64; ``dlc`` (N,) int64 0..8; ``data`` (N, 8)
    uint8 (bytes past dlc are zero); ``where`` (N,) int64 line number (logs) or frame number (live).
    """

    t_s: NDArray[np.float64]
    can_id: NDArray[np.int64]
    dlc: NDArray[np.int64]
    data: NDArray[np.uint8]
    where: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @staticmethod
    def empty() -> Block:
        return Block(np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64),
                     np.zeros((0, 8), np.uint8), np.zeros(0, np.int64))

    @staticmethod
    def concat(blocks: list[Block]) -> Block:
        if not blocks:
            return Block.empty()
        if len(blocks) == 1:
            return blocks[0]
        return Block(np.concatenate([b.t_s for b in blocks]), np.concatenate([b.can_id for b in blocks]),
                     np.concatenate([b.dlc for b in blocks]), np.concatenate([b.data for b in blocks]),
                     np.concatenate([b.where for b in blocks]))

    def head(self, n: int) -> Block:
        return Block(self.t_s[:n], self.can_id[:n], self.dlc[:n], self.data[:n], self.where[:n])

    def take(self, mask: NDArray[np.bool_]) -> Block:
        return Block(self.t_s[mask], self.can_id[mask], self.dlc[mask], self.data[mask], self.where[mask])


@dataclass
class Event:
    """Something in the input that is not a kept frame.

    ``kind`` is one of EVENT_KINDS; ``where`` a line or frame number; ``text`` what was seen;
    ``value`` the dropped-frame count of a DROPCOUNT line or the id of an extended frame."""

    where: int
    kind: str
    text: str
    value: int = 0


@dataclass
class Tally:
    """Counts of everything that was not a kept camera frame. ``strict`` makes each fatal."""

    name: str
    unit: str = "line"
    strict: bool = False
    malformed: int = 0
    malformed_lines: list[int] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    unknown_ids: Counter[str] = field(default_factory=Counter)
    error_frames: int = 0
    remote_frames: int = 0
    fd_frames: int = 0
    dropcount: int = 0
    truncated: str | None = None

    def event(self, ev: Event) -> None:
        """Count one event; raise InvalidInput naming its place when strict."""
        text = f"{self.unit} {ev.where}: {ev.text}"
        if self.strict and ev.kind != "extended":
            raise InvalidInput(f"{self.name}: {text} (--strict)")
        if ev.kind == "malformed":
            self.malformed += 1
            if len(self.malformed_lines) < MAX_LISTED:
                self.malformed_lines.append(int(ev.where))
        elif ev.kind == "remote":
            self.remote_frames += 1
        elif ev.kind == "fd":
            self.fd_frames += 1
        elif ev.kind == "error":
            self.error_frames += 1
        elif ev.kind == "dropcount":
            self.dropcount += int(ev.value)
        elif ev.kind == "truncated":
            self.truncated = ev.text
            log.warning("%s: %s", self.name, self.truncated)
        elif ev.kind == "extended":
            self.unknown_ids[f"{ev.value:08X}"] += 1
            return  # an id we do not use, not a problem of the input
        if len(self.problems) < MAX_LISTED:
            self.problems.append(text)
        log.debug("%s: %s", self.name, text)


@dataclass
class ProgressInfo:
    """What a progress line shows."""

    frames: int
    elapsed_s: float
    per_camera: dict[int, int]
    read_bytes: int = 0                # of a log replayed from a regular file:
    size_bytes: int | None = None      # how far (None: a live bus, a pipe, a python-can format)

    @property
    def rate_fps(self) -> float:
        return self.frames / self.elapsed_s if self.elapsed_s > 0 else 0.0


class Sink:
    """Decodes blocks, keeps counts and health, buffers frames and writes them as chunks.

    ``rig`` None means the default mapping (base 0x64, 16 cameras, y1023). Camera ids are decoded
    for ``max(16, highest rig camera id + 1)`` cameras so that a camera missing from the rig is
    still recognised (and reported with ``in_rig`` false). ``writer`` may be None until the first
    :meth:`flush` (a replay opens its file once the log's hash is known)."""

    def __init__(self, writer: CaptureWriter | None, rig: Rig | None, tally: Tally) -> None:
        self.writer = writer
        self.tally = tally
        self.base_id = rig.can.base_id if rig is not None else protocol.Mapping().base_id
        self.absent_rule = rig.can.absent_rule if rig is not None else "y1023"
        n_cam = 16 if rig is None else max(16, max(c.camera_id for c in rig.cameras) + 1)
        self.n_ids = protocol.decode_id_count(n_cam)
        self.health = HealthTracker(rig)
        self.size = (rig.image.width, rig.image.height) if rig is not None else None
        self.frames = 0
        self.points = 0
        self.absent_points = 0
        self.end_time_s: float | None = None
        self._pending: list[ChunkArrays] = []
        self._pending_n = 0

    @property
    def pending(self) -> int:
        """Frames decoded but not yet written."""
        return self._pending_n

    def health_counts(self) -> dict[int, int]:
        """Frames so far per camera id (for progress lines)."""
        return {c: st.frames for c, st in sorted(self.health.cams.items())}

    def add(self, block: Block, events: list[Event] | None = None, limit: int | None = None) -> None:
        """Count ``events`` and decode and buffer ``block`` (strict: the earliest problem raises);
        ``limit`` keeps at most that many of the block's valid frames (``--frames``)."""
        ids = block.can_id
        is_cam = protocol.decode_ids(ids, self.base_id, self.n_ids)[2]
        bad = is_cam & (block.dlc != 8)
        evs = list(events or ())
        if bad.any():
            evs += [Event(int(block.where[i]), "malformed",
                          f"id {int(ids[i]):03X} with DLC {int(block.dlc[i])}, expected 8")
                    for i in np.flatnonzero(bad)]
            evs.sort(key=lambda e: e.where)
        for ev in evs:
            self.tally.event(ev)
        if bad.any():
            block = block.take(~bad)
            is_cam = is_cam[~bad]
        if limit is not None and len(block) > limit:
            block, is_cam = block.head(max(limit, 0)), is_cam[:max(limit, 0)]
        if len(block) == 0:
            return
        self._decode(block, is_cam)

    def _decode(self, block: Block, is_cam: NDArray[np.bool_]) -> None:
        ids = block.can_id
        if not is_cam.all():
            other, counts = np.unique(ids[~is_cam], return_counts=True)
            for i, c in zip(other.tolist(), counts.tolist(), strict=True):
                self.tally.unknown_ids[f"{i:03X}"] += c
        cam, slot, _ = protocol.decode_ids(ids, self.base_id, self.n_ids)
        pts = protocol.decode_payloads(block.data)
        absent_a = np.asarray(protocol.is_absent(pts[:, 0], pts[:, 1], self.absent_rule))
        absent_b = np.asarray(protocol.is_absent(pts[:, 2], pts[:, 3], self.absent_rule))
        all_cam = bool(is_cam.all())
        if not all_cam:
            absent_a = absent_a | ~is_cam
            absent_b = absent_b | ~is_cam
        if self.size is not None:   # points off the sensor: counted per camera, stored as absent
            absent_a, absent_b = self._off_image(cam, pts, absent_a, absent_b)
        n_cam = int(is_cam.sum())
        present = 2 * n_cam - int(np.count_nonzero(absent_a[is_cam] if not all_cam else absent_a)) \
            - int(np.count_nonzero(absent_b[is_cam] if not all_cam else absent_b))
        self.points += present
        self.absent_points += 2 * n_cam - present
        if all_cam:
            self.health.add(block.t_s, cam, slot, pts, absent_a, absent_b)
        else:
            self.health.add(block.t_s[is_cam], cam[is_cam], slot[is_cam], pts[is_cam],
                            absent_a[is_cam], absent_b[is_cam])
        self.frames += len(block)
        self.end_time_s = float(block.t_s[-1])
        self._pending.append(ChunkArrays(block.t_s, ids, block.dlc, block.data, cam, slot, pts,
                                         ~is_cam, absent_a, absent_b))
        self._pending_n += len(block)

    def _off_image(self, cam: NDArray[np.int64], pts: NDArray[np.int64], absent_a: NDArray[np.bool_],
                   absent_b: NDArray[np.bool_]) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        assert self.size is not None
        w, h = self.size
        off_a = ~absent_a & ((pts[:, 0] >= w) | (pts[:, 1] >= h))
        off_b = ~absent_b & ((pts[:, 2] >= w) | (pts[:, 3] >= h))
        if not (off_a.any() or off_b.any()):
            return absent_a, absent_b
        idx = np.flatnonzero(off_a | off_b)   # camera frames only (absent otherwise)
        self.health.out_of_image(cam[idx], off_a[idx].astype(np.int64) + off_b[idx].astype(np.int64))
        return absent_a | off_a, absent_b | off_b

    def flush(self, min_frames: int | None = None) -> None:
        """Write the buffered frames as one chunk line; with ``min_frames``, as one chunk per run
        of at least that many frames (in order; the rest goes into the last chunk)."""
        if not self._pending:
            return
        if self.writer is None:
            raise RuntimeError("Sink.flush before a writer was set")
        groups: list[list[ChunkArrays]] = [[]]
        count = 0
        for part in self._pending:
            if min_frames is not None and count >= min_frames:
                groups.append([])
                count = 0
            groups[-1].append(part)
            count += len(part.t_s)
        self._pending = []
        self._pending_n = 0
        for parts in groups:
            if len(parts) == 1:
                arrays = parts[0]
            else:
                arrays = ChunkArrays(*(np.concatenate([getattr(p, f) for p in parts])
                                       for f in ChunkArrays.__dataclass_fields__))
            self.writer.write_chunk_arrays(arrays)

    def trailer(self, stop_reason: str, *, lines: int | None = None, reconnects: int = 0,
                error: str | None = None) -> CaptureTrailer:
        """The trailer model for what was seen so far (call flush() first). A log found truncated
        ends ``truncated`` instead of ``end``, the cut described in ``error``."""
        t = self.tally
        if stop_reason == "end" and t.truncated:
            stop_reason, error = "truncated", error or t.truncated
        return CaptureTrailer(
            type="trailer", frames=self.frames, points=self.points, absent_points=self.absent_points,
            malformed=t.malformed, malformed_lines=t.malformed_lines,
            unknown_ids=dict(sorted(t.unknown_ids.items())), error_frames=t.error_frames,
            remote_frames=t.remote_frames, fd_frames=t.fd_frames, dropcount=t.dropcount,
            end_time_s=self.end_time_s, stop_reason=stop_reason, cameras=self.health.report(),
            problems=t.problems, lines=lines, reconnects=reconnects, error=error,
        )
