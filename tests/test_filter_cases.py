"""The filter on synthetic captures with one known fault each (tests/synth_capture.py).

Synthetic noise is 0.4 px per coordinate before integer rounding, so a 10-sample blink has a
standard error of about 0.49 / sqrt(10) ~ 0.16 px: 0.5 px (3 standard errors) is the position
tolerance used throughout."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from pixart_cli import io
from pixart_cli.filter import stage
from pixart_cli.merge import stage as merge
from pixart_cli.models.rig import Rig
from tests.synth_capture import Blob, Scene, write_capture

TOL_PX = 0.5

BOARD = [(300.0, 300.0), (360.0, 300.0), (360.0, 330.0), (300.0, 330.0)]


@pytest.fixture
def rig(sample_rig_path: Path) -> Rig:
    return io.read_model(sample_rig_path, Rig)


def _shift(uvs: list[tuple[float, float]], du: float, dv: float = 0.0) -> list[tuple[float, float]]:
    return [(u + du, v + dv) for u, v in uvs]


def _filter(tmp_path: Path, rig: Rig, scene: Scene, duration_s: float,
            params: stage.FilterParams | None = None, seed: int = 0):
    path = tmp_path / "raw.json"
    write_capture(path, rig, scene, duration_s, seed=seed)
    return stage.run(str(path), rig, params)


def _blinks_of(blinks, cam: int):
    return [b for b in blinks.blinks if b.camera_id == cam]


def _assert_matches(found, truth: list[tuple[float, float]]) -> None:
    assert len(found) == len(truth)
    for b, (u, v) in zip(sorted(found, key=lambda b: b.t_start_s), truth, strict=True):
        assert abs(b.u - u) < TOL_PX and abs(b.v - v) < TOL_PX, (b, u, v)


@pytest.mark.parametrize("offset_px", [4.0, 8.0, 20.0])
def test_static_blob_beside_blinking_led(tmp_path: Path, rig: Rig, offset_px: float) -> None:
    # sunlight: a static blob in slot 0 for the whole capture, offset_px from LED 1; the LED takes
    # slot 1, so a slot-based reader would have to guess
    scene = Scene(blobs=[Blob(0, 0.0, 10.0, BOARD[0][0] - offset_px, BOARD[0][1])])
    scene.press(rig, 2.0, {0: BOARD, 1: _shift(BOARD, 200)})
    blinks = _filter(tmp_path, rig, scene, 6.0)
    _assert_matches(_blinks_of(blinks, 0), BOARD)
    assert {b.slot for b in _blinks_of(blinks, 0)} == {1}
    assert blinks.cameras[0].rejected.get("long") == 1
    sets = merge.run([blinks], rig)
    assert [o.complete for o in sets.observations] == [True, True]


@pytest.mark.parametrize("replace", [True, False])
def test_jump_during_a_blink(tmp_path: Path, rig: Rig, replace: bool) -> None:
    # a far single-sample jump in the middle of LED 2 (replacing the LED's point or added to it)
    scene = Scene(jumps=[(0, 2.0 + 0.2 + 0.2 + 0.05, 900.0, 700.0, replace)])
    scene.press(rig, 2.0, {0: BOARD})
    blinks = _filter(tmp_path, rig, scene, 4.0)
    found = _blinks_of(blinks, 0)
    _assert_matches(found, BOARD)
    assert blinks.rejected.get("jump") == 1
    led2 = sorted(found, key=lambda b: b.t_start_s)[1]
    assert led2.n_samples >= 9 - int(replace)  # the jump broke nothing


def test_near_jump_is_an_outlier(tmp_path: Path, rig: Rig) -> None:
    # a jump 4 px away replaces one sample: within the gate, so it joins the track, and the
    # joint 2-D trimming drops it (4 px is > 4 robust sigmas of 0.49 px)
    scene = Scene(jumps=[(0, 2.0 + 0.2 + 0.05, BOARD[0][0] + 3.0, BOARD[0][1] - 3.0, True)])
    scene.press(rig, 2.0, {0: BOARD})
    blinks = _filter(tmp_path, rig, scene, 4.0)
    found = sorted(_blinks_of(blinks, 0), key=lambda b: b.t_start_s)
    _assert_matches(found, BOARD)
    assert found[0].n_outliers == 1


def test_lost_frames_and_chunking_do_not_matter(tmp_path: Path, rig: Rig) -> None:
    scene = Scene(lost_frame_rate=0.03)
    rng = np.random.default_rng(5)
    for k in range(6):
        scene.press(rig, 1.0 + 1.2 * k, {c: _shift(BOARD, *rng.uniform(0, 400, 2)) for c in range(4)})
    path = tmp_path / "raw.json"
    write_capture(path, rig, scene, 9.0, seed=3)
    small = stage.run(str(path), rig, stage.FilterParams(batch_frames=37))
    big = stage.run(str(path), rig)
    assert small.blinks == big.blinks and small.rejected == big.rejected
    assert len(big.blinks) >= 6 * 4 * 4 - 2  # a 3 % frame loss may cost a blink, rarely


def test_stuck_axis_flags_the_camera(tmp_path: Path, rig: Rig) -> None:
    scene = Scene(stuck={2: ("x", 517)})
    for k in range(3):
        scene.press(rig, 1.0 + 1.5 * k, {c: _shift(BOARD, 50 * c, 30 * k) for c in range(4)})
    blinks = _filter(tmp_path, rig, scene, 6.0)
    cam2 = blinks.cameras[2]
    assert cam2.stuck_axis == "x" and cam2.blinks == 0 and cam2.rejected["stuck_axis"] == 12
    assert all(c.stuck_axis is None and c.blinks == 12 for c in blinks.cameras if c.camera_id != 2)
    sets = merge.run([blinks], rig)
    assert {o.camera_id for o in sets.observations} == {0, 1, 3}


def test_moving_board_blink_is_rejected_as_drift(tmp_path: Path, rig: Rig) -> None:
    # camera 0's LED 1 moves 1.5 px per sample; merge still knows which LED is which (the drift
    # track's timing is kept), so camera 0 gets a partial observation with LED 1 missing
    scene = Scene()
    scene.press(rig, 2.0, {1: _shift(BOARD, 200)})
    scene.blobs.append(Blob(0, 2.2, 2.3, 100.0, 100.0, du=150.0))
    scene.press(rig, 2.0, {0: [None, *BOARD[1:]]})
    blinks = _filter(tmp_path, rig, scene, 4.0)
    assert blinks.cameras[0].rejected.get("drift") == 1
    assert [t.reason for t in blinks.timing_only] == ["drift"]
    sets = merge.run([blinks], rig)
    obs = {o.camera_id: o for o in sets.observations}
    assert obs[0].points[0] is None and not obs[0].complete
    assert obs[0].points[1] == pytest.approx(list(BOARD[1]), abs=TOL_PX)


def test_short_and_long_blobs_are_counted(tmp_path: Path, rig: Rig) -> None:
    scene = Scene(blobs=[Blob(0, 1.0, 1.03, 500, 500), Blob(0, 2.0, 2.6, 600, 600)])
    blinks = _filter(tmp_path, rig, scene, 4.0)
    assert blinks.blinks == []
    assert blinks.rejected == {"short": 1, "long": 1}


def _peak_bytes(path: Path, rig: Rig) -> int:
    tracemalloc.start()
    try:
        stage.run(str(path), rig, stage.FilterParams(batch_frames=2000))
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_memory_does_not_grow_with_capture_length(tmp_path: Path, rig: Rig) -> None:
    # a static blob for the whole capture (one track as long as the capture) and jumps: the peak
    # of a 4x longer capture stays within 1.5x (batches are the same size; a growing buffer would
    # scale ~4x)
    peaks = []
    for seconds in (10.0, 40.0):
        scene = Scene(blobs=[Blob(c, 0.0, seconds, 400, 300) for c in range(4)],
                      jumps=[(c, t, 50.0, 60.0, False) for c in range(4)
                             for t in np.arange(0.5, seconds, 0.5)])
        path = tmp_path / f"raw{int(seconds)}.json"
        write_capture(path, rig, scene, seconds)
        peaks.append(_peak_bytes(path, rig))
    assert peaks[1] < 1.5 * peaks[0], peaks


def test_axis_that_sticks_midway(tmp_path: Path, rig: Rig) -> None:
    # camera 1 works for two presses, then its x sticks for the last two: only those are rejected
    rig_scene = Scene()
    for k in range(4):
        rig_scene.press(rig, 1.0 + 1.5 * k, {1: _shift(BOARD, 0, 40 * k)})
    path = tmp_path / "raw.json"
    write_capture(path, rig, rig_scene, 7.5)
    good = stage.run(str(path), rig)
    assert len(good.blinks) == 16 and good.cameras[1].stuck_axis is None
    # rewrite the x of camera 1 to 411 after t = 4 s (the last two presses)
    import orjson

    lines = path.read_bytes().splitlines()
    out = []
    for raw in lines:
        obj = orjson.loads(raw)
        if obj["type"] == "chunk":
            for i, t in enumerate(obj["t_s"]):
                if t > 1004.0:
                    for col in ("xa", "xb"):
                        if obj[col][i] is not None:
                            obj[col][i] = 411
        out.append(orjson.dumps(obj))
    path.write_bytes(b"\n".join(out) + b"\n")
    blinks = stage.run(str(path), rig)
    cam = blinks.cameras[1]
    assert cam.stuck_axis == "x" and cam.rejected["stuck_axis"] == 8 and cam.blinks == 8
    assert all(b.t_start_s < 1004.0 for b in blinks.blinks)
