"""A small synthetic capture generator for the filter and merge tests (independent of the simulator).

Blobs are intervals during which one camera sees a point at a (possibly drifting) pixel position.
Each camera samples at ``rate_hz`` with its own phase; a sample is two CAN frames (slots 0-1 and
2-3) with the same ``t_s``. Like the PixArt, a blob keeps its slot while it persists and a new blob
takes the lowest free slot. Coordinates are rounded to integers after Gaussian noise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pixart_cli.formats.capture import CaptureWriter
from pixart_cli.models.capture import CaptureHeader, CaptureTrailer
from pixart_cli.models.rig import Rig


@dataclass
class Blob:
    """One camera sees a point at (u, v) + (du, dv) * (t - t_on) for t_on <= t < t_off."""

    cam: int
    t_on: float
    t_off: float
    u: float
    v: float
    du: float = 0.0
    dv: float = 0.0


@dataclass
class Scene:
    """What a synthetic capture contains."""

    blobs: list[Blob] = field(default_factory=list)
    jumps: list[tuple[int, float, float, float, bool]] = field(default_factory=list)
    """(cam, t, u, v, replace): a one-sample point; replace=True moves the blob seen at that
    sample (if any) instead of adding a point."""
    lost_frame_rate: float = 0.0
    stuck: dict[int, tuple[str, int]] = field(default_factory=dict)  # cam -> (axis, value)
    truth: list[dict[int, list[list[float] | None]]] = field(default_factory=list)
    press_times: list[float] = field(default_factory=list)

    def press(self, rig: Rig, t_press: float, views: dict[int, list[tuple[float, float] | None]],
              du: float = 0.0, dv: float = 0.0) -> None:
        """Add one press: per camera, the true (u, v) of each LED or None when unseen."""
        b = rig.board.blink
        for cam, uvs in views.items():
            for i, uv in enumerate(uvs):
                if uv is None:
                    continue
                t_on = t_press + b.lead_s + i * b.period_s
                self.blobs.append(Blob(cam, t_on, t_on + b.on_s, uv[0], uv[1], du, dv))
        self.truth.append({c: [None if uv is None else [float(uv[0]), float(uv[1])] for uv in uvs]
                           for c, uvs in views.items()})
        self.press_times.append(t_press)


def write_capture(path: Path, rig: Rig, scene: Scene, duration_s: float, *, t0: float = 1000.0,
                  noise_px: float = 0.4, seed: int = 0, chunk_frames: int = 500) -> int:
    """Write the scene as a capture file; returns the number of frames written."""
    rng = np.random.default_rng(seed)
    rate = rig.sample_rate_hz
    cams = sorted(c.camera_id for c in rig.cameras)
    jumps: dict[int, list[tuple[float, float, float, bool]]] = {}
    for cam, t, u, v, rep in scene.jumps:
        jumps.setdefault(cam, []).append((t, u, v, rep))
    frames: list[tuple[float, int, int, list[int | None]]] = []
    for cam in cams:
        phase = rng.uniform(0, 1 / rate)
        blobs = [b for b in scene.blobs if b.cam == cam]
        slots: dict[int, int] = {}  # blob index -> slot
        for k in range(int(duration_s * rate)):
            t = t0 + phase + k / rate
            active = [i for i, b in enumerate(blobs) if b.t_on <= t - t0 < b.t_off]
            slots = {i: s for i, s in slots.items() if i in active}
            for i in active:
                if i not in slots:
                    free = [s for s in range(4) if s not in slots.values()]
                    if free:
                        slots[i] = free[0]
            pts: list[tuple[float, float] | None] = [None] * 4
            for i, s in slots.items():
                b = blobs[i]
                dt = t - t0 - b.t_on
                pts[s] = (b.u + b.du * dt, b.v + b.dv * dt)
            for jt, ju, jv, rep in jumps.get(cam, []):
                if abs(t - t0 - jt) < 0.5 / rate:
                    idx = next((s for s in range(4) if pts[s] is not None), None) if rep else None
                    if idx is None:
                        idx = next((s for s in range(4) if pts[s] is None), None)
                    if idx is not None:
                        pts[idx] = (ju, jv)
            vals: list[int | None] = []
            for pt in pts:
                if pt is None:
                    vals += [None, None]
                    continue
                x = int(np.clip(np.rint(pt[0] + rng.normal(0, noise_px)), 0, 1022))
                y = int(np.clip(np.rint(pt[1] + rng.normal(0, noise_px)), 0, 1022))
                if cam in scene.stuck:
                    axis, value = scene.stuck[cam]
                    x, y = (value, y) if axis == "x" else (x, value)
                vals += [x, y]
            for half in (0, 1):
                if scene.lost_frame_rate and rng.random() < scene.lost_frame_rate:
                    continue
                frames.append((t, cam, 2 * half, vals[4 * half:4 * half + 4]))
    frames.sort(key=lambda f: (f[0], f[1], f[2]))
    header = CaptureHeader(schema_version="pixart.capture/1", type="header",
                           source={"kind": "log", "path": "synthetic"}, rig=rig,
                           base_id=rig.can.base_id, tool_version="test")
    base = rig.can.base_id
    with CaptureWriter(path, header, fsync=False) as w:
        for a in range(0, len(frames), chunk_frames):
            block = frames[a:a + chunk_frames]
            cols: dict[str, list] = {k: [] for k in ("t_s", "can_id", "dlc", "data", "camera_id",
                                                     "slot", "xa", "ya", "xb", "yb")}
            for t, cam, slot, v in block:
                raw = [1023 if x is None else x for x in v]
                cols["t_s"].append(t)
                cols["can_id"].append(base + 2 * cam + slot // 2)
                cols["dlc"].append(8)
                cols["data"].append("".join(f"{x:04X}" for x in raw))
                cols["camera_id"].append(cam)
                cols["slot"].append(slot)
                for name, x in zip(("xa", "ya", "xb", "yb"), v, strict=True):
                    cols[name].append(x)
            w.write_chunk(cols)
        w.write_trailer(CaptureTrailer(type="trailer", frames=len(frames)))
    return len(frames)
