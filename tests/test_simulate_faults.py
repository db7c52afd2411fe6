"""Injected faults appear in the log exactly where truth.json says they are."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pixart_cli.models.truth import Truth
from pixart_cli.simulate import stage as simulate
from tests.test_simulate_helpers import led_at, parse_candump, points

BASE = 100


@pytest.fixture(scope="module")
def faulty(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Truth]:
    """Every fault at once on the lab rig: sun on camera 0, camera 1 silent, camera 2 stuck x."""
    out = tmp_path_factory.mktemp("faulty")
    truth = simulate.run(simulate.preset("ceiling4"), out, presses=25, seed=21, glitch_rate=0.01,
                         lost_rate=0.01, sun_camera=0, silent_camera=1, silent_duration_s=15.0,
                         stuck_camera=2, stuck_axis="x", moving_fraction=0.5, noise_px=0.3)
    return out, truth


def _faults(truth: Truth, kind: str) -> list:
    return [f for f in truth.faults if f.kind == kind]


def test_sun_blob_holds_slot_0_and_leds_move_to_slot_1(faulty: tuple[Path, Truth]) -> None:
    out, truth = faulty
    (sun,) = _faults(truth, "sun")
    assert sun.camera_id == 0 and sun.detail is not None
    u, v = (float(s) for s in sun.detail.split("(")[1].split(")")[0].split(","))
    pts = points(parse_candump(out / "capture.log"), BASE)
    cam0 = pts["cam"] == 0
    jumps = {round(f.t_start_s * 1e6) for f in _faults(truth, "jump") if f.camera_id == 0}
    steady = cam0 & (pts["slot"] == 0) & ~np.isin(pts["t_us"], list(jumps))
    # noise 0.3 px + rounding: a static blob stays within 2 px (> 5 sigma) of its place
    assert steady.sum() > 1000
    assert np.abs(pts["x"][steady] - u).max() <= 2 and np.abs(pts["y"][steady] - v).max() <= 2
    lit = cam0 & (pts["slot"] == 1)
    press, _ = led_at(truth, pts["t_us"][lit], 0)
    assert lit.sum() > 0 and (press >= 0).mean() > 0.95  # slot 1 carries the LEDs (and rare jumps)
    assert not (pts["slot"][cam0] >= 2).any()
    # no other camera has a static blob: its points outside the LED windows are all recorded jumps
    other = pts["cam"] == 3
    press3, _ = led_at(truth, pts["t_us"][other], 3)
    jumps3 = {round(f.t_start_s * 1e6) for f in _faults(truth, "jump") if f.camera_id == 3}
    assert (press3 >= 0).sum() > 100 and (press3 < 0).sum() > 0
    assert set(pts["t_us"][other][press3 < 0].tolist()) <= jumps3


def test_silent_camera_sends_nothing_in_its_window(faulty: tuple[Path, Truth]) -> None:
    out, truth = faulty
    (silent,) = _faults(truth, "silent")
    assert silent.camera_id == 1 and silent.t_start_s is not None and silent.t_end_s is not None
    log = parse_candump(out / "capture.log")
    cam = (log.can_id - BASE) // 2
    t = log.t_us / 1e6
    # frame stamps = sample time + latency (< 1 ms): allow 2 ms at the window's edges
    inside = (t > silent.t_start_s + 0.002) & (t < silent.t_end_s)
    assert not (inside & (cam == 1)).any()
    assert (inside & (cam == 0)).sum() > 100 * (silent.t_end_s - silent.t_start_s)
    assert ((cam == 1) & (t < silent.t_start_s)).any()


def test_stuck_axis_is_constant(faulty: tuple[Path, Truth]) -> None:
    out, truth = faulty
    (stuck,) = _faults(truth, "stuck_axis")
    assert stuck.camera_id == 2 and stuck.detail is not None
    value = int(stuck.detail.split("=")[1].split()[0])
    pts = points(parse_candump(out / "capture.log"), BASE)
    cam2 = pts["cam"] == 2
    assert cam2.sum() > 50
    assert (pts["x"][cam2] == value).all()
    assert len(np.unique(pts["y"][cam2])) > 10  # the other axis still moves


def test_jumps_and_lost_frames_where_truth_says(faulty: tuple[Path, Truth]) -> None:
    out, truth = faulty
    log = parse_candump(out / "capture.log")
    cam = (log.can_id - BASE) // 2
    assert truth.fault_counts["jump"] == len(_faults(truth, "jump")) > 0
    assert truth.fault_counts["lost"] == len(_faults(truth, "lost")) > 0
    for f in _faults(truth, "jump"):
        assert f.t_start_s is not None and f.detail is not None
        slot = int(f.detail.split()[1])
        hit = (cam == f.camera_id) & (np.abs(log.t_us - f.t_start_s * 1e6) <= 1) & \
            ((log.can_id - BASE) % 2 == slot // 2)
        assert hit.sum() == 1, f"jump at {f.t_start_s} camera {f.camera_id}: frame not logged"
        x, y = log.coords[hit][0, 2 * (slot % 2): 2 * (slot % 2) + 2]
        assert y != 1023  # the jumped point is present
    # lost: per camera, logged frames + lost frames = 2 x samples; each lost stamp is a half sample
    pairs: dict[int, int] = {}
    for f in _faults(truth, "lost"):
        assert f.camera_id is not None and f.t_start_s is not None
        pairs[f.camera_id] = pairs.get(f.camera_id, 0) + 1
        same = (cam == f.camera_id) & (np.abs(log.t_us - f.t_start_s * 1e6) <= 1)
        assert same.sum() <= 1
    for c in truth.cameras:
        mine = cam == c.camera_id
        stamps = np.unique(log.t_us[mine])
        full = sum(1 for _ in stamps)  # samples with at least one frame
        # a sample whose both frames are lost leaves no stamp: count those from the truth
        both = {}
        for f in _faults(truth, "lost"):
            if f.camera_id == c.camera_id and f.t_start_s is not None:
                key = round(f.t_start_s * 1e6)
                both[key] = both.get(key, 0) + 1
        n_both = sum(1 for v in both.values() if v == 2)
        assert mine.sum() + pairs.get(c.camera_id, 0) == 2 * (full + n_both)


def test_moving_start_drifts_then_settles(faulty: tuple[Path, Truth]) -> None:
    out, truth = faulty
    pts = points(parse_candump(out / "capture.log"), BASE)
    moving = [p for p in truth.presses if p.moving_start]
    assert moving and truth.fault_counts["moving"] == len(moving) == len(_faults(truth, "moving"))
    checked = 0
    for p in moving:
        assert p.moving_until_s is not None and p.led_on_s is not None
        for s in p.sightings:
            if s.camera_id in (1, 2) or s.samples[0] < 5 or s.uv[0] is None:
                continue  # camera 1 may be silent, camera 2 has a stuck axis
            cam = next(c for c in truth.cameras if c.camera_id == s.camera_id)
            t = pts["t_us"] / 1e6 - (cam.latency_s or 0)
            sel = (pts["cam"] == s.camera_id) & (t >= p.led_on_s[0]) & (t < p.led_off_s[0]) \
                & (pts["slot"] == (1 if s.camera_id == 0 else 0))
            xy = np.stack([pts["x"][sel], pts["y"][sel]], axis=1).astype(float)
            d = np.linalg.norm(xy - s.uv[0], axis=1)
            before = t[sel] < p.moving_until_s
            if before.sum() < 3:
                continue
            # 3 px/sample at ~2 m: the earliest samples are many px off, the steps are ~3 px
            assert d[before].max() > 5
            steps = np.linalg.norm(np.diff(xy[before], axis=0), axis=1)
            assert 1 < np.median(steps) < 8
            checked += 1
    assert checked >= 1
    # the samples of later LEDs (board still) are within the noise of the truth
    for p in moving:
        for s in p.sightings:
            if s.camera_id != 3 or s.uv[3] is None or s.samples[3] == 0:
                continue
            t = pts["t_us"] / 1e6
            sel = (pts["cam"] == 3) & (np.abs(t - 0.05 - p.led_on_s[3]) < 0.045)
            xy = np.stack([pts["x"][sel], pts["y"][sel]], axis=1)
            near = np.linalg.norm(xy - s.uv[3], axis=1) < 2.5
            assert near.mean() > 0.8  # jumps (1 %) are the exceptions
