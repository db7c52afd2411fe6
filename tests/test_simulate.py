"""The simulator against itself and against independent readers: pixels, frames, blink timing,
presets, determinism, python-can formats and the CLI."""

from __future__ import annotations

import math
from pathlib import Path

import can
import numpy as np
import orjson
import pytest

from pixart_cli import cameras, io, protocol
from pixart_cli.errors import UsageError
from pixart_cli.models.rig import Rig
from pixart_cli.models.truth import Truth
from pixart_cli.simulate import stage as simulate
from tests.test_simulate_helpers import parse_candump, points, project_truth, residuals

ROOT = Path(__file__).resolve().parent.parent
CLEAN = dict(glitch_rate=0.0, lost_rate=0.0, moving_fraction=0.0)


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Truth]:
    """20 presses on the lab rig with no faults (noise 0.4 px)."""
    out = tmp_path_factory.mktemp("clean")
    truth = simulate.run(simulate.preset("ceiling4"), out, presses=20, seed=11, **CLEAN)
    return out, truth


def test_ceiling4_preset_equals_sample_rig() -> None:
    assert simulate.preset("ceiling4") == io.read_model(ROOT / "samples" / "rig.json", Rig)


def test_ceiling16_grid_and_yaw_pattern() -> None:
    rig = simulate.preset("ceiling16")
    assert [c.camera_id for c in rig.cameras] == list(range(16))
    lab = simulate.preset("ceiling4")
    for cam in rig.cameras:
        k = cam.camera_id
        assert cam.pose_guess is not None
        x, y, z, *rv = cam.pose_guess.value
        assert (x, y, z) == (float(k % 4), float(k // 4), 2.6)
        lab_guess = lab.cameras[k % 4].pose_guess
        assert lab_guess is not None
        assert rv == lab_guess.value[3:]  # same yaw pattern as the lab, camera k % 4
    assert rig.cameras[2].pose_guess is not None
    assert rig.cameras[2].pose_guess.value[3:] == [3.1416, 0.0, 0.0]


def test_unknown_preset_and_option() -> None:
    with pytest.raises(UsageError, match="ceiling4"):
        simulate.preset("attic")
    with pytest.raises(UsageError, match="unknown option 'wobble'"):
        simulate.run(simulate.preset("ceiling4"), Path("/nonexistent"), presses=1, seed=0, wobble=1)


def test_logged_pixels_match_projected_truth(clean_run: tuple[Path, Truth]) -> None:
    out, truth = clean_run
    rig = io.read_model(out / "rig.json", Rig)
    board = np.array(rig.board.points_m)
    r, counts = residuals(parse_candump(out / "capture.log"), truth, board, rig.can.base_id)
    assert r.shape[0] > 1000
    # Logged = round(true + N(0, s)): per-coordinate RMS sqrt(s^2 + 1/12) (rounding adds a uniform
    # 1-px quantisation, variance 1/12). With > 2000 coordinates the RMS estimate's relative sigma is
    # < 1.6 %, so +-8 % is > 5 sigma; a wrong pose or model gives pixels, not tenths.
    expected = math.sqrt(0.4**2 + 1 / 12)
    rms = float(np.sqrt(np.mean(r**2)))
    assert abs(rms / expected - 1) < 0.08, (rms, expected)
    assert abs(float(r.mean())) < 0.05  # unbiased
    # the truth's sample counts and noise-free projections agree with the log
    for p in truth.presses:
        for s in p.sightings:
            for k, n in enumerate(s.samples):
                assert counts.get((p.index, s.camera_id, k), 0) == n
                if n:
                    uv, _ = project_truth(truth, s.camera_id, np.array(p.T_ref_board), board[k:k + 1])
                    assert s.uv[k] is not None and np.allclose(s.uv[k], uv[0], atol=1e-6)
    assert sum(counts.values()) == sum(sum(s.samples) for p in truth.presses for s in p.sightings)


def test_frames_decode_to_camera_and_slots(clean_run: tuple[Path, Truth]) -> None:
    out, truth = clean_run
    rig = io.read_model(out / "rig.json", Rig)
    log = parse_candump(out / "capture.log")
    assert log.channels == {"slcan0"}
    assert (np.diff(log.t_us) >= 0).all(), "timestamps must be non-decreasing"
    cam, first_slot, ok = protocol.decode_ids(log.can_id, rig.can.base_id, 2 * len(rig.cameras))
    assert ok.all()
    # without lost frames, every sample is two frames (pair 0 then 1) with the same timestamp
    order = np.lexsort((log.can_id, log.t_us))
    ids, t = log.can_id[order], log.t_us[order]
    assert (ids[0::2] % 2 == rig.can.base_id % 2).all() and (ids[1::2] == ids[0::2] + 1).all()
    assert (t[0::2] == t[1::2]).all()
    # per camera, one sample per period (about rate * duration samples)
    duration = (truth.t_end_s or 0) - (truth.t_start_s or 0)
    for c in truth.cameras:
        n = int(((cam == c.camera_id) & (first_slot == 0)).sum())
        assert abs(n - duration * truth.rate_hz) <= 2
    # slots 2 and 3 are never used here; absent slots carry 1023 in both coordinates
    second = first_slot == 2
    assert (log.coords[second] == 1023).all()
    absent = log.coords[:, 1] == 1023
    assert (log.coords[absent, 0] == 1023).all()
    # python-can's own candump reader sees the same frames
    frames = list(can.LogReader(str(out / "capture.log")))
    assert len(frames) == len(log.t_us)
    for j in (0, len(frames) // 2, len(frames) - 1):
        msg = frames[j]
        assert msg.arbitration_id == log.can_id[j] and not msg.is_extended_id and msg.dlc == 8
        assert round(msg.timestamp * 1e6) == log.t_us[j]
        assert protocol.decode_payload(bytes(msg.data)) == tuple(log.coords[j])


def test_truth_pose_ranges(tmp_path: Path) -> None:
    nominal = simulate.preset("ceiling4")
    truth = simulate.run(nominal, tmp_path, presses=40, seed=5, glitch_rate=0.0)
    assert io.read_model(tmp_path / "rig.json", Rig) == nominal  # rig.json is the nominal rig
    for cam, nom in zip(truth.cameras, nominal.cameras, strict=True):
        a, beta, fu, fv, u0, v0 = cam.values
        assert 0 <= a <= 0.08 and beta == 1.0
        assert abs(fu / 1175 - 1) <= 0.03 + 1e-9 and abs(fv / fu - 1) <= 0.0031
        assert abs(u0 - 512) <= 15 and abs(v0 - 384) <= 15
        assert nom.pose_guess is not None
        T = np.array(cam.T_ref_cam)
        assert np.abs(T[:3, 3] - nom.pose_guess.value[:3]).max() <= 0.05 + 1e-9
        assert T[2, 2] < -0.99  # still looking down
    flat = [p for p in truth.presses if not p.tilted]
    tilted = [p for p in truth.presses if p.tilted]
    assert flat and tilted
    board_centre = np.array(nominal.board.points_m).mean(axis=0)
    for p in flat:
        T = np.array(p.T_ref_board)
        assert np.allclose(T[:3, 2], [0, 0, 1]) and abs(T[2, 3] - 0.45) < 1e-9
        c = T[:3, :3] @ board_centre + T[:3, 3]
        assert -1e-9 <= c[0] <= 1 + 1e-9 and -1e-9 <= c[1] <= 1 + 1e-9  # inside the footprint
    for p in tilted:
        T = np.array(p.T_ref_board)
        tilt = math.degrees(math.acos(T[2, 2]))
        assert 0 < tilt <= 40 + 1e-6 and abs(tilt - (p.tilt_deg or 0)) < 1e-3
        assert 0.3 <= T[2, 3] + (T[:3, :3] @ board_centre)[2] <= 1.3
    # LED emission: no sighting beyond the cut-off angle
    for p in truth.presses:
        for s in p.sightings:
            assert s.angle_deg is not None
            for n, ang in zip(s.samples, s.angle_deg, strict=True):
                assert n == 0 or ang < 30.0


def test_exact_rig_is_the_truth(tmp_path: Path) -> None:
    nominal = simulate.preset("ceiling4")
    truth = simulate.run(nominal, tmp_path, presses=2, seed=3, truth_rig=True)
    for cam, nom in zip(truth.cameras, nominal.cameras, strict=True):
        assert cam.values == nom.values
        assert nom.pose_guess is not None
        assert np.allclose(np.array(cam.T_ref_cam)[:3, 3], nom.pose_guess.value[:3])


def test_deterministic_for_a_seed(tmp_path: Path) -> None:
    rig = simulate.preset("ceiling4")
    for name, seed in (("a", 7), ("b", 7), ("c", 8)):
        simulate.run(rig, tmp_path / name, presses=4, seed=seed, sun=True, stuck_camera=1)
    assert (tmp_path / "a" / "capture.log").read_bytes() == (tmp_path / "b" / "capture.log").read_bytes()
    assert (tmp_path / "a" / "truth.json").read_bytes() == (tmp_path / "b" / "truth.json").read_bytes()
    assert (tmp_path / "a" / "capture.log").read_bytes() != (tmp_path / "c" / "capture.log").read_bytes()


@pytest.mark.parametrize("fmt", ["asc", "blf"])
def test_python_can_formats_read_back(tmp_path: Path, fmt: str) -> None:
    rig = simulate.preset("ceiling4")
    simulate.run(rig, tmp_path / "log", presses=2, seed=4)
    simulate.run(rig, tmp_path / fmt, presses=2, seed=4, fmt=fmt)
    ref = parse_candump(tmp_path / "log" / "capture.log")
    reader = (can.ASCReader(str(tmp_path / fmt / "capture.asc"), relative_timestamp=False)
              if fmt == "asc" else can.BLFReader(str(tmp_path / fmt / "capture.blf")))
    msgs = list(reader)
    assert len(msgs) == len(ref.t_us)
    ids = np.array([m.arbitration_id for m in msgs])
    data = np.frombuffer(b"".join(bytes(m.data) for m in msgs), dtype=np.uint8).reshape(-1, 8)
    t = np.array([m.timestamp for m in msgs])
    assert (ids == ref.can_id).all()
    assert (protocol.decode_payloads(data) == ref.coords).all()
    ref_t = ref.t_us / 1e6
    if fmt == "asc":
        # ASC stores microsecond times relative to a header start that python-can writes with a
        # sub-second resolution of its own: compare relative times to 2 us, the start to 1 s
        assert abs(t[0] - ref_t[0]) < 1.0
        t, ref_t = t - t[0], ref_t - ref_t[0]
    assert np.abs(t - ref_t).max() < 2e-6  # BLF: nanosecond stamps, ASC: 1 us text


def test_gzip_capture_is_the_same_log(tmp_path: Path) -> None:
    rig = simulate.preset("ceiling4")
    simulate.run(rig, tmp_path / "plain", presses=2, seed=9)
    truth = simulate.run(rig, tmp_path / "gz", presses=2, seed=9, gzip=True)
    assert truth.capture == "capture.log.gz"
    a = parse_candump(tmp_path / "plain" / "capture.log")
    b = parse_candump(tmp_path / "gz" / "capture.log.gz")
    assert (a.t_us == b.t_us).all() and (a.coords == b.coords).all()


def test_streaming_blocks_keep_time_order(tmp_path: Path) -> None:
    """Short blocks (many boundaries) and a duration instead of a press count."""
    truth = simulate.run(simulate.preset("ceiling16"), tmp_path, presses=0, seed=2, duration_s=12.0,
                         block_s=0.5, lost_rate=0.0)
    log = parse_candump(tmp_path / "capture.log")
    assert (np.diff(log.t_us) >= 0).all()
    assert len(log.t_us) == truth.n_frames
    assert truth.t_end_s is not None and truth.t_start_s is not None
    assert truth.t_end_s - truth.t_start_s == pytest.approx(12.0)
    # 16 cameras x 2 frames x 100 Hz x 12 s, give or take one sample per camera
    assert abs(len(log.t_us) - 16 * 2 * 100 * 12) <= 16 * 2
    # 1 s lead-in, presses of 1 s with 1-3 s gaps, 1 s tail: 3 to 5 presses fit in 12 s
    assert 3 <= len(truth.presses) <= 5
    last = truth.presses[-1]
    assert last.led_off_s is not None and last.led_off_s[-1] <= truth.t_end_s - 1.0 + 0.1 + 1e-6


def test_cli_writes_three_valid_files(tmp_path: Path, pixart, sample_rig_path: Path) -> None:
    out = tmp_path / "sim"
    result = pixart(["simulate", "--rig", sample_rig_path, "--out", out, "--presses", 3, "--seed", 1,
                     "--sun"])
    assert "simulate:" in result.output and "3 presses" in result.output
    for name in ("capture.log", "truth.json", "rig.json"):
        assert (out / name).is_file()
    pixart(["validate", out / "truth.json", out / "rig.json"])
    truth = orjson.loads((out / "truth.json").read_bytes())
    assert [f["kind"] for f in truth["faults"]].count("sun") == 1
    pixart(["simulate", "--preset", "ceiling4", "--rig", sample_rig_path, "--out", out], expect=2)
    pixart(["simulate", "--out", out], expect=2)
    pixart(["simulate", "--preset", "ceiling4", "--out", out, "--format", "asc", "--gzip"], expect=2)
    pixart(["simulate", "--preset", "ceiling4", "--out", out, "--stuck-camera", 9], expect=2)


def test_gzip_capture_is_deterministic(tmp_path: Path) -> None:
    rig = simulate.preset("ceiling4")
    for name in ("a", "b"):
        simulate.run(rig, tmp_path / name, presses=1, seed=2, gzip=True)
    assert (tmp_path / "a" / "capture.log.gz").read_bytes() == (tmp_path / "b" / "capture.log.gz").read_bytes()


@pytest.mark.parametrize("model", sorted(cameras.MODELS))
def test_every_camera_model_projects_consistently(tmp_path: Path, model: str) -> None:
    """The simulator works with any registered model: logged pixels = the model's projection of the
    truth within the noise."""
    lab = simulate.preset("ceiling4").model_dump()
    values = [float(v) for v in cameras.get(model).from_pinhole(1175.0, 1175.0, 512.0, 384.0)]
    for cam in lab["cameras"]:
        cam["model"], cam["values"] = model, values
    rig = Rig.model_validate(lab)
    truth = simulate.run(rig, tmp_path, presses=8, seed=13, noise_px=0.5, **CLEAN)
    assert all(c.model == model for c in truth.cameras)
    r, _ = residuals(parse_candump(tmp_path / "capture.log"), truth, np.array(rig.board.points_m),
                     rig.can.base_id)
    assert r.shape[0] > 200
    # > 400 coordinates: the RMS estimate's relative sigma < 3.5 %; +-15 % is > 4 sigma
    expected = math.sqrt(0.5**2 + 1 / 12)
    assert abs(float(np.sqrt(np.mean(r**2))) / expected - 1) < 0.15


def test_truth_projection_matches_opencv(tmp_path: Path) -> None:
    """Independent check of the truth's noise-free pixels: cv2.projectPoints with the same pose and
    OpenCV-order radial-tangential intrinsics."""
    import cv2

    lab = simulate.preset("ceiling4").model_dump()
    for cam in lab["cameras"]:
        cam["model"], cam["values"] = "radtan", [1175.0, 1180.0, 510.0, 386.0, -0.12, 0.05, 0.001,
                                                 -0.002, 0.01]
    rig = Rig.model_validate(lab)
    truth = simulate.run(rig, tmp_path, presses=6, seed=17, **CLEAN)
    board = np.array(rig.board.points_m)
    checked = 0
    for p in truth.presses:
        for s in p.sightings:
            cam = next(c for c in truth.cameras if c.camera_id == s.camera_id)
            fx, fy, cx, cy, k1, k2, p1, p2, k3 = cam.values
            T_cam_board = np.linalg.inv(np.array(cam.T_ref_cam)) @ np.array(p.T_ref_board)
            rvec, _ = cv2.Rodrigues(T_cam_board[:3, :3])
            uv, _ = cv2.projectPoints(board, rvec, T_cam_board[:3, 3],
                                      np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]),
                                      np.array([k1, k2, p1, p2, k3]))
            for k, mine in enumerate(s.uv):
                if mine is not None:
                    assert np.allclose(mine, uv[k, 0], atol=1e-6)
                    checked += 1
    assert checked >= 8


def test_cli_preset_rig_and_bad_rig(tmp_path: Path, pixart, sample_rig_dict: dict) -> None:
    pixart(["-q", "simulate", "--preset", "ceiling4", "--out", tmp_path / "p", "--presses", 1,
            "--capture-name", "lab.log.gz"])
    assert io.read_model(tmp_path / "p" / "rig.json", Rig) == io.read_model(ROOT / "samples" / "rig.json", Rig)
    assert parse_candump(tmp_path / "p" / "lab.log.gz").t_us.size > 1000
    del sample_rig_dict["cameras"][1]["pose_guess"]
    bad = tmp_path / "bad.json"
    bad.write_bytes(orjson.dumps(sample_rig_dict))
    result = pixart(["simulate", "--rig", bad, "--out", tmp_path / "b"], expect=3)
    assert f"{bad}: cameras[1].pose_guess" in result.output
    assert not (tmp_path / "b" / "capture.log").exists()


@pytest.mark.parametrize("t0_us", [1_765_000_000_000_000, 1_999_999_999_999_990, 12_345_678])
def test_candump_writer_matches_python_can(tmp_path: Path, t0_us: int) -> None:
    """The vectorised writer against python-can's CanutilsLogWriter on random frames, including
    microsecond and second roll-overs and (last case) times too small for the fast path."""
    from pixart_cli.simulate.engine import Frames
    from pixart_cli.simulate.writers import format_candump

    rng = np.random.default_rng(1)
    n = 500
    t_us = t0_us + np.sort(np.concatenate([rng.integers(0, 3_000_000, n - 4), [0, 999_999, 1_000_000,
                                                                               1_000_001]]))
    frames = Frames(t_us.astype(np.int64), rng.integers(0, 0x800, n).astype(np.int64),
                    rng.integers(0, 256, (n, 8)).astype(np.uint8))
    frames.data[:4] = [[0] * 8, [255] * 8, [0x0F] * 8, [0xF0] * 8]
    path = tmp_path / "ref.log"
    writer = can.CanutilsLogWriter(str(path), channel="slcan0")
    for t, cid, data in zip(frames.t_us.tolist(), frames.can_id.tolist(), frames.data, strict=True):
        writer.on_message_received(can.Message(timestamp=t / 1e6, arbitration_id=cid,
                                               is_extended_id=False, data=bytes(data)))
    writer.stop()
    ref = [line.removesuffix(" R") for line in path.read_text().splitlines()]
    assert format_candump(frames).decode("ascii").splitlines() == ref


@pytest.mark.parametrize("blink", [None, {"lead_s": 0.3, "on_s": 0.2, "off_s": 0.15}],
                         ids=["default", "custom"])
def test_led_windows_follow_the_rigs_blink_schedule(tmp_path: Path, blink: dict | None) -> None:
    # The other timing checks compare logged points with the truth's own led_on_s/led_off_s, so a
    # simulator with a wrong schedule (and a truth that agrees with it) would pass them. Here the
    # windows come from the rig alone: LED k is on over [t_press + lead + k (on + off), + on).
    rig = simulate.preset("ceiling4")
    if blink is not None:
        rig = rig.model_copy(update={"board": rig.board.model_copy(
            update={"blink": rig.board.blink.model_validate(blink)})})
    b = rig.board.blink
    expected = (0.2, 0.1, 0.1) if blink is None else (0.3, 0.2, 0.15)
    assert (b.lead_s, b.on_s, b.off_s) == expected  # the schedule the test believes in
    truth = simulate.run(rig, tmp_path, presses=6, seed=3, **CLEAN)
    n = len(rig.board.points_m)
    # Unix times ~1.8e9 s: float64 resolution ~2.4e-7 s, so 1e-6 s is exact up to rounding
    for p in truth.presses:
        assert p.led_on_s is not None and p.led_off_s is not None
        on = p.t_press_s + b.lead_s + np.arange(n) * (b.on_s + b.off_s)
        assert np.allclose(p.led_on_s, on, rtol=0, atol=1e-6), (p.index, p.led_on_s, on)
        assert np.allclose(p.led_off_s, on + b.on_s, rtol=0, atol=1e-6)
    # and the logged points: every one lies in a window of the rig's schedule (camera latency
    # removed), and a camera that saw an LED logged it for about on_s * rate samples
    pts = points(parse_candump(tmp_path / "capture.log"), rig.can.base_id)
    rate = rig.sample_rate_hz
    counts: list[int] = []
    for cam in truth.cameras:
        sel = pts["cam"] == cam.camera_id
        t = pts["t_us"][sel] / 1e6 - (cam.latency_s or 0.0)
        led = np.full(t.shape, -1)
        for p in truth.presses:
            for k in range(n):
                a = p.t_press_s + b.lead_s + k * (b.on_s + b.off_s)
                inside = (t >= a - 1e-6) & (t < a + b.on_s + 1e-6)
                led[inside] = k
                if inside.any():
                    counts.append(int(inside.sum()))
        assert (led >= 0).all(), f"camera {cam.camera_id}: a point outside the rig's schedule"
    # samples every 1/rate s (clean run: none lost): at most on_s * rate + 1 (phase) per window;
    # an LED near a camera's cutoff angle is seen for fewer, but most are seen throughout
    assert len(counts) > 20 and max(counts) <= b.on_s * rate + 1
    assert abs(float(np.median(counts)) - b.on_s * rate) <= 1, counts
