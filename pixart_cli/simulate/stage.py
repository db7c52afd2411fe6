"""Stage ``simulate``: a seeded rig simulator that writes a CAN capture, its ground truth and the rig.

``run(rig, out_dir, ...)`` treats ``rig`` as the nominal rig a user would write, perturbs it into the
truth (unless ``exact=True`` / ``truth_rig=True``), simulates the presses and streams
``out_dir/capture.<ext>``, then writes ``truth.json`` and ``rig.json`` (the nominal rig). See
docs/simulate.md and the modules of :mod:`pixart_cli.simulate`.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from pixart_cli import io
from pixart_cli.models.rig import Rig
from pixart_cli.models.truth import (
    Truth,
    TruthCamera,
    TruthFault,
    TruthPress,
    TruthRobot,
    TruthSighting,
)
from pixart_cli.simulate import presets
from pixart_cli.simulate.engine import BlockStream, Tally, block_count
from pixart_cli.simulate.options import FORMATS, SimOptions
from pixart_cli.simulate.scene import Scene, brightness, build_scene
from pixart_cli.simulate.writers import CaptureWriter

log = logging.getLogger(__name__)

PRESETS = tuple(presets.PRESETS)
__all__ = ["FORMATS", "PRESETS", "SimOptions", "preset", "run"]


def preset(name: str) -> Rig:
    """The bundled rig ``ceiling4`` (the lab, equal to samples/rig.json) or ``ceiling16``."""
    return presets.preset(name)


def run(rig: Rig, out_dir: Path, *, presses: int, seed: int, rate_hz: float = 100.0,
        noise_px: float = 0.4, glitch_rate: float = 0.005, sun: bool = False, fmt: str = "log",
        progress: Callable[[int, int], None] | None = None, **faults: Any) -> Truth:
    """Simulate ``presses`` presses of the board under ``rig`` and write the three files.

    ``faults`` takes any other :class:`SimOptions` field (e.g. ``lost_rate``, ``silent_camera``,
    ``stuck_camera``, ``moving_fraction``, ``duration_s``, ``gzip``, ``exact``/``truth_rig``).
    ``progress(done, total)`` is called after each time block. Returns the truth (also written)."""
    opts = SimOptions.from_kwargs(presses=presses, seed=seed, rate_hz=rate_hz, noise_px=noise_px,
                                  glitch_rate=glitch_rate, sun=sun, fmt=fmt, **faults)
    out = Path(out_dir)
    capture_name = opts.capture_file_name()
    for name in (capture_name, "truth.json", "rig.json"):
        io.check_writable(out / name)
    scene = build_scene(rig, opts)
    stream = BlockStream(scene)
    total = block_count(scene)
    with CaptureWriter(out / capture_name, opts.fmt, gzipped=opts.gzipped, channel=opts.channel) as w:
        for done, frames in enumerate(stream, start=1):
            w.write(frames)
            if progress is not None:
                progress(done, total)
    truth = make_truth(scene, stream.tally, capture_name)
    io.write_model(out / "truth.json", truth)
    if scene.robots:  # the rig.json of a driving run describes its robots (for pixart track)
        rig = rig.model_copy(update={"robots": [r.robot for r in scene.robots]})
    io.write_model(out / "rig.json", rig)
    log.info("simulate: %d frames, %d presses -> %s", stream.tally.n_frames, len(scene.presses), out)
    return truth


def _matrix(T: np.ndarray) -> list[list[float]]:
    return [[float(v) for v in row] for row in T]


def make_truth(scene: Scene, tally: Tally, capture_name: str) -> Truth:
    """The Truth model of a finished simulation."""
    opts, t0 = scene.opts, scene.t0_s
    blink = scene.rig.board.blink
    cams = [TruthCamera(name=c.name, camera_id=c.camera_id, model=c.model,
                        values=[float(v) for v in c.values], T_ref_cam=_matrix(c.T_ref_cam),
                        phase_s=c.phase_s, period_s=c.period_s, latency_s=c.latency_s)
            for c in scene.cams]
    L = len(scene.points_m)
    presses = []
    for p in scene.presses:
        sightings = []
        for ci, cam in enumerate(scene.cams):
            counts = tally.counts[p.index, ci]
            if not counts.any():
                continue
            vis = scene.visible[p.index, ci]
            ang = scene.angle_deg[p.index, ci]
            sightings.append(TruthSighting(
                camera_id=cam.camera_id, samples=[int(n) for n in counts],
                uv=[[float(x) for x in scene.uv[p.index, ci, k]] if vis[k] else None for k in range(L)],
                angle_deg=[round(float(a), 3) for a in ang],
                brightness=[round(float(b), 4) for b in brightness(ang, opts.led_half_angle_deg)]))
        on = [t0 + p.t_press_s + blink.lead_s + k * blink.period_s for k in range(L)]
        presses.append(TruthPress(
            index=p.index, t_press_s=t0 + p.t_press_s, T_ref_board=_matrix(p.T_ref_board),
            tilted=p.tilted, moving_start=p.moving, sightings=sightings, tilt_deg=round(p.tilt_deg, 3),
            led_on_s=on, led_off_s=[t + blink.on_s for t in on],
            moving_until_s=t0 + p.t_stop_s if p.moving else None))
    return Truth(
        schema_version="pixart.truth/1", seed=opts.seed, noise_px=opts.noise_px, rate_hz=opts.rate_hz,
        cameras=cams, presses=presses, faults=_faults(scene, tally), fault_counts=_fault_counts(scene, tally),
        capture=capture_name, format=opts.fmt, t_start_s=t0, t_end_s=t0 + scene.t_end_s,
        n_frames=tally.n_frames, exact=opts.exact, options=_options_dict(opts),
        robots=_robots(scene) if scene.robots else None)


def _robots(scene: Scene) -> list[TruthRobot]:
    """True robot paths at the truth rate, Unix time, heading wrapped into (-pi, pi]."""
    out = []
    for i, r in enumerate(scene.robots):
        theta = (r.theta + np.pi) % (2 * np.pi) - np.pi
        rows = np.c_[np.round(scene.t0_s + r.t_s, 6), np.round(r.xy, 6), np.round(theta, 6)]
        out.append(TruthRobot(name=r.robot.name, blink_phase_s=r.phase_s, trajectory=rows.tolist(),
                              outer_seen_s=scene.robot_slots.outer_intervals(i, scene.t0_s)))
    return out


def _faults(scene: Scene, tally: Tally) -> list[TruthFault]:
    t0, out = scene.t0_s, []
    end = t0 + scene.t_end_s
    if scene.sun_camera is not None and scene.sun_uv is not None:
        u, v = (float(x) for x in scene.sun_uv)
        out.append(TruthFault(kind="sun", camera_id=scene.cams[scene.sun_camera].camera_id,
                              t_start_s=t0, t_end_s=end,
                              detail=f"static blob in slot 0 at ({u:.1f}, {v:.1f}) px; LEDs in slot 1"))
    if scene.silent is not None:
        ci, a, b = scene.silent
        out.append(TruthFault(kind="silent", camera_id=scene.cams[ci].camera_id, t_start_s=t0 + a,
                              t_end_s=t0 + min(b, scene.t_end_s), detail="no frames sent"))
    if scene.stuck is not None:
        ci, axis, value = scene.stuck
        out.append(TruthFault(kind="stuck_axis", camera_id=scene.cams[ci].camera_id, t_start_s=t0,
                              t_end_s=end, detail=f"{'xy'[axis]} = {value} for every present point"))
    for p in scene.presses:
        if p.moving:
            speed = float(np.linalg.norm(p.velocity_m_s))
            out.append(TruthFault(kind="moving", camera_id=None, t_start_s=t0 + p.t_press_s,
                                  t_end_s=t0 + p.t_stop_s,
                                  detail=f"press {p.index}: board moving at {speed:.3f} m/s"))
    for kind, cam_id, t_us, detail in tally.events:  # the logged stamp, exact to the microsecond
        out.append(TruthFault(kind=kind, camera_id=cam_id, t_start_s=t_us / 1e6, t_end_s=t_us / 1e6,
                              detail=detail))
    return out


def _fault_counts(scene: Scene, tally: Tally) -> dict[str, int]:
    counts = dict(sorted(tally.fault_counts.items()))
    counts["moving"] = sum(p.moving for p in scene.presses)
    for kind, on in (("sun", scene.sun_camera is not None), ("silent", scene.silent is not None),
                     ("stuck_axis", scene.stuck is not None)):
        counts[kind] = int(on)
    return dict(sorted(counts.items()))


def _options_dict(opts: SimOptions) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in dataclasses.fields(opts):
        value = getattr(opts, f.name)
        if f.name == "robots" and not value:
            continue  # runs without robots keep their truth.json unchanged
        if f.name == "plan_poses":
            if value is not None:
                out["plan_presses"] = len(value)
            continue
        out[f.name] = list(value) if isinstance(value, tuple) else value
    return out
