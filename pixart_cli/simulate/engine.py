"""Sample and frame generation, one time block at a time (vectorised per camera).

Each camera samples at its own clock (``TrueCamera.phase_s + k * period_s`` plus Gaussian jitter).
A sample sees at most one lit LED (the blink is one LED at a time) and, on the sun camera, the static
false blob, which holds slot 0 for the whole capture so the LED takes slot 1. Every sample becomes two
CAN frames (slots 0-1 and 2-3) with the same host receive time; absent slots are (1023, 1023).
Block ``b`` holds the samples whose nominal time is in ``[b * block_s, (b + 1) * block_s)``; the
caller merges blocks in time order (see :class:`BlockStream`).
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pixart_cli.protocol import ABSENT
from pixart_cli.simulate.robots import fill_slots
from pixart_cli.simulate.scene import Scene

log = logging.getLogger(__name__)

JITTER_CLIP = 3.3
"""Timing jitter is clipped to +-JITTER_CLIP sigma, which bounds how far a block's frames can reach."""


@dataclass
class Frames:
    """A batch of CAN frames: receive time (N,) int64 Unix microseconds, id (N,) int64, payload (N, 8)."""

    t_us: NDArray[np.int64]
    can_id: NDArray[np.int64]
    data: NDArray[np.uint8]

    @staticmethod
    def empty() -> Frames:
        return Frames(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 8), np.uint8))

    def __len__(self) -> int:
        return int(self.t_us.size)

    @staticmethod
    def concat(parts: list[Frames]) -> Frames:
        if not parts:
            return Frames.empty()
        return Frames(np.concatenate([p.t_us for p in parts]), np.concatenate([p.can_id for p in parts]),
                      np.concatenate([p.data for p in parts]))

    def take(self, idx: NDArray[np.int64] | NDArray[np.bool_]) -> Frames:
        return Frames(self.t_us[idx], self.can_id[idx], self.data[idx])


@dataclass
class Tally:
    """What the generator did, accumulated over blocks: logged LED samples per (press, camera, LED),
    fault events (capped) and fault counts."""

    counts: NDArray[np.int64]  # (Pr, C, L)
    max_records: int
    events: list[tuple[str, int, int, str]] = field(default_factory=list)  # kind, cam, t_us, detail
    fault_counts: Counter[str] = field(default_factory=Counter)
    n_frames: int = 0
    n_samples: int = 0

    def record(self, kind: str, camera_id: int, t_us: NDArray[np.int64], detail: list[str]) -> None:
        """Count events and keep the first ``max_records`` (logged receive time, Unix us)."""
        self.fault_counts[kind] += int(t_us.size)
        room = max(self.max_records - len(self.events), 0)
        for t, d in zip(t_us[:room].tolist(), detail[:room], strict=False):
            self.events.append((kind, camera_id, int(t), d))


def block_count(scene: Scene) -> int:
    """Number of time blocks covering the capture."""
    return max(1, math.ceil(scene.t_end_s / scene.opts.block_s))


@dataclass
class _BlockDraws:
    """The random draws of one camera's block, always made in this order (so enabling one effect
    does not move the others): sample times (with jitter), detection, glitch and frame-loss
    uniforms, pixel noise (LED, sun blob) and the glitch jump targets."""

    t: NDArray[np.float64]  # (n,) sample times, s after t0
    u_detect: NDArray[np.float64]  # (n,)
    u_glitch: NDArray[np.float64]  # (n,)
    u_lost: NDArray[np.float64]  # (n, 2) per frame
    noise: NDArray[np.float64]  # (n, 2, 2) per sample: LED, sun blob
    jump_xy: NDArray[np.float64]  # (n, 2)


def _camera_block(scene: Scene, ci: int, b: int, tally: Tally) -> Frames:
    """The frames of camera index ``ci`` in block ``b``."""
    cam = scene.cams[ci]
    draws = _block_draws(scene, ci, b)
    if draws is None:
        return Frames.empty()
    p, led, detect, uv = _board_sightings(scene, ci, draws)
    slots, glitch, target = _block_slots(scene, ci, b, draws, detect, uv)
    alive = np.ones(len(draws.t), dtype=bool)
    if scene.silent is not None and scene.silent[0] == ci:
        alive = ~((draws.t >= scene.silent[1]) & (draws.t < scene.silent[2]))
    keep = (draws.u_lost >= scene.opts.lost_rate) & alive[:, None]  # (n, 2) per frame
    t_us = np.rint((draws.t + cam.latency_s) * 1e6).astype(np.int64) + round(scene.t0_s * 1e6)
    _tally_block(scene, ci, tally, draws, p, led, detect, glitch, target, alive, keep, t_us)
    n = len(t_us)
    coords = slots.reshape(n, 2, 4).astype(">u2")  # (n, pair, xa ya xb yb) big-endian
    data = coords.view(np.uint8).reshape(n, 2, 8)
    ids = scene.rig.can.base_id + 2 * cam.camera_id + np.array([0, 1], dtype=np.int64)
    frames = Frames(np.repeat(t_us, 2), np.tile(ids, n), data.reshape(2 * n, 8))
    return frames.take(keep.reshape(-1))


def _block_draws(scene: Scene, ci: int, b: int) -> _BlockDraws | None:
    """The samples camera ``ci`` takes in block ``b`` and their random draws (None: no samples)."""
    opts, cam = scene.opts, scene.cams[ci]
    W, H = scene.rig.image.width, scene.rig.image.height
    lo_t = b * opts.block_s
    hi_t = min((b + 1) * opts.block_s, scene.t_end_s)
    k0 = max(0, math.ceil((lo_t - cam.phase_s) / cam.period_s))
    k1 = max(k0, math.ceil((hi_t - cam.phase_s) / cam.period_s))
    n = k1 - k0
    if n <= 0:
        return None
    rng = np.random.default_rng(np.random.SeedSequence([opts.seed, 0xB10C, b, ci]))
    jitter = np.clip(rng.normal(0.0, opts.jitter_s, n), -JITTER_CLIP * opts.jitter_s,
                     JITTER_CLIP * opts.jitter_s)
    t = cam.phase_s + np.arange(k0, k1) * cam.period_s + jitter
    u_detect, u_glitch = rng.random(n), rng.random(n)
    u_lost = rng.random((n, 2))
    noise = rng.normal(0.0, opts.noise_px, (n, 2, 2))
    jump_xy = rng.uniform([0.0, 0.0], [W, H], (n, 2))
    return _BlockDraws(t, u_detect, u_glitch, u_lost, noise, jump_xy)


def _board_sightings(scene: Scene, ci: int, draws: _BlockDraws
                     ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_], NDArray[np.float64]]:
    """Per sample: the press and LED of the lit window, whether camera ``ci`` detects it, and its
    noise-free pixel (moved back along the board's path while the board is still moving)."""
    t, n = draws.t, len(draws.t)
    w = np.searchsorted(scene.win_start, t, side="right") - 1
    wc = np.clip(w, 0, None)
    if scene.win_start.size:
        lit = (w >= 0) & (t < scene.win_end[wc])
        p, led = scene.win_press[wc], scene.win_led[wc]
    else:  # no presses (a driving run): nothing of the board is lit
        lit, wc = np.zeros(n, bool), np.zeros(n, np.int64)
        p = led = wc
    if scene.presses:
        detect = lit & scene.visible[p, ci, led] & (draws.u_detect < scene.p_detect[p, ci, led])
        uv = scene.uv[p, ci, led].copy()
        moving = np.array([pr.moving for pr in scene.presses], dtype=bool)
        t_stop = np.array([pr.t_stop_s for pr in scene.presses])
        mv = detect & moving[p] & (t < t_stop[p])
        if mv.any():
            uv[mv] = _moving_uv(scene, ci, p[mv], led[mv], t[mv] - t_stop[p[mv]])
    else:
        detect, uv = np.zeros(n, bool), np.zeros((n, 2))
    return p, led, detect, uv


def _block_slots(scene: Scene, ci: int, b: int, draws: _BlockDraws, detect: NDArray[np.bool_],
                 uv: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.int64]]:
    """The four blob slots of each sample (sun blob, LED, robots, then glitches and a stuck axis),
    with the glitch mask and the slot each glitch hit."""
    W, H = scene.rig.image.width, scene.rig.image.height
    n = len(draws.t)
    slots = np.full((n, 4, 2), ABSENT, dtype=np.int64)
    led_slot = 0
    if scene.sun_camera == ci and scene.sun_uv is not None:
        slots[:, 0] = _pixels(scene.sun_uv + draws.noise[:, 1], W, H)
        led_slot = 1
    slots[detect, led_slot] = _pixels(uv[detect] + draws.noise[detect, 0], W, H)
    if scene.robots:
        fill_slots(scene, ci, b, draws.t, slots)

    glitch = draws.u_glitch < scene.opts.glitch_rate
    target = np.where(detect, led_slot, 0)
    if glitch.any():
        slots[glitch, target[glitch]] = _pixels(np.floor(draws.jump_xy[glitch]), W, H)
    if scene.stuck is not None and scene.stuck[0] == ci:
        _, axis, value = scene.stuck
        present = slots[:, :, 1] != ABSENT
        slots[:, :, axis] = np.where(present, value, slots[:, :, axis])
    return slots, glitch, target


def _tally_block(scene: Scene, ci: int, tally: Tally, draws: _BlockDraws, p: NDArray[np.int64],
                 led: NDArray[np.int64], detect: NDArray[np.bool_], glitch: NDArray[np.bool_],
                 target: NDArray[np.int64], alive: NDArray[np.bool_], keep: NDArray[np.bool_],
                 t_us: NDArray[np.int64]) -> None:
    """Count the logged LED sightings and live samples, and record the jumps and lost frames."""
    cam, n = scene.cams[ci], len(t_us)
    logged_led = detect & ~glitch & keep[:, 0]  # the LED rides in the first frame (slot 0 or 1)
    index: Any = (p[logged_led], ci, led[logged_led])  # numpy's stubs reject a mixed index tuple
    np.add.at(tally.counts, index, 1)
    tally.n_samples += int(alive.sum())
    g = glitch & keep[np.arange(n), target // 2]
    if g.any():
        tally.record("jump", cam.camera_id, t_us[g], [f"slot {s}" for s in target[g]])
    lost = (draws.u_lost < scene.opts.lost_rate) & alive[:, None]
    if lost.any():
        rows, pairs = np.nonzero(lost)
        tally.record("lost", cam.camera_id, t_us[rows],
                     [f"frame {q} (slots {2 * q}-{2 * q + 1})" for q in pairs])


def _pixels(uv: NDArray[np.float64], W: int, H: int) -> NDArray[np.int64]:
    """Round to the integer pixel grid and clip into the image (N, 2); y stays below 1023 (the
    absent marker) even for a sensor taller than the PixArt's 768 rows."""
    out = np.rint(uv).astype(np.int64)
    out[:, 0] = np.clip(out[:, 0], 0, W - 1)
    out[:, 1] = np.clip(out[:, 1], 0, min(H - 1, ABSENT - 1))
    return out


def _moving_uv(scene: Scene, ci: int, p: NDArray[np.int64], led: NDArray[np.int64],
               dt: NDArray[np.float64]) -> NDArray[np.float64]:
    """Noise-free pixels (N, 2) of LEDs on a board still moving: the final pose shifted by
    ``velocity * dt`` (dt < 0 before the stop). Points the model cannot project keep NaN-free zeros."""
    T = np.array([pr.T_ref_board for pr in scene.presses])[p]  # (N, 4, 4)
    v = np.array([pr.velocity_m_s for pr in scene.presses])[p]  # (N, 3)
    X = np.einsum("nij,nj->ni", T[:, :3, :3], scene.points_m[led]) + T[:, :3, 3] + v * dt[:, None]
    uv, ok, _ = scene.cams[ci].project(X)
    return np.where(ok[:, None], uv, scene.uv[p, ci, led])


class BlockStream:
    """Iterate the capture's frames in time order, block by block, with bounded memory.

    A frame of block b can be later than the first frames of block b+1 only by the clipped jitter, so
    each block keeps back the frames after ``block end - max jitter`` and merges them into the next."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        shape = (len(scene.presses), len(scene.cams), len(scene.points_m))
        self.tally = Tally(np.zeros(shape, dtype=np.int64), scene.opts.max_fault_records)

    def __iter__(self) -> Iterator[Frames]:
        scene, opts = self.scene, self.scene.opts
        carry = Frames.empty()
        t0_us = round(scene.t0_s * 1e6)
        n_blocks = block_count(scene)
        for b in range(n_blocks):
            parts = [carry] + [_camera_block(scene, ci, b, self.tally) for ci in range(len(scene.cams))]
            merged = Frames.concat(parts)
            order = np.lexsort((merged.can_id, merged.t_us))
            merged = merged.take(order)
            if b + 1 < n_blocks:
                cut = t0_us + int(((b + 1) * opts.block_s - JITTER_CLIP * opts.jitter_s) * 1e6) - 1
                split = int(np.searchsorted(merged.t_us, cut, side="left"))
                out, carry = merged.take(np.arange(split)), merged.take(np.arange(split, len(merged)))
            else:
                out, carry = merged, Frames.empty()
            self.tally.n_frames += len(out)
            if len(out):
                yield out
