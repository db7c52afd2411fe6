"""``pixart track`` and ``simulate --robots``: options, bad input, the robots in the rig, seeds."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pixart_cli import io
from pixart_cli.errors import EXIT_INVALID_INPUT as EXIT_INVALID
from pixart_cli.errors import EXIT_USAGE
from pixart_cli.models.rig import Rig
from pixart_cli.models.truth import Truth
from pixart_cli.track.filter import RobotFilter, wrap
from tests.conftest import SAMPLES, run_cli
from tests.test_track_sim import true_calib

ROBOT = {"name": "tb1", "led_offsets_m": [-0.06, 0.0, 0.09], "height_m": 0.45,
         "blink": {"slot_s": 0.05, "codes": ["11110000", "1", "11111100"]}}


def _rig(tmp_path: Path, robots: Any) -> Path:
    data = json.loads((SAMPLES / "rig.json").read_text())
    if robots is not None:
        data["robots"] = robots
    path = tmp_path / "rig.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(("robots", "where"), [
    ([{**ROBOT, "blink": {"codes": ["1", "1"]}}], "robots.0: Value error, blink.codes: expected one code per LED"),
    ([{**ROBOT, "blink": {"codes": ["1x", "1", "10"]}}], "robots.0.blink.codes"),
    ([{**ROBOT, "blink": {"codes": ["110", "1", "1100"]}}], "robots.0.blink.codes"),
    ([ROBOT, ROBOT], "robots[1].name: duplicate robot name"),
    ([{**ROBOT, "led_offsets_m": [0.0, 0.005, 0.09]}], "closer than 10 mm"),
])
def test_bad_robots_name_file_and_place(tmp_path: Path, robots: Any, where: str) -> None:
    res = run_cli(["validate", _rig(tmp_path, robots)], expect=EXIT_INVALID)
    assert "rig.json" in res.output and "Traceback" not in res.output
    assert where.split(":")[0].replace("[", ".").replace("]", "") in res.output.replace("[", ".").replace("]", ""), res.output


def test_rig_without_robots_keeps_its_bytes(tmp_path: Path) -> None:
    rig = io.read_model(SAMPLES / "rig.json", Rig)
    assert rig.robots is None and "robots" not in io.dump_json(rig).decode()
    with_robots = io.read_model(_rig(tmp_path, [ROBOT]), Rig)
    assert with_robots.robots is not None and with_robots.robots[0].blink.cycle == 8


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("drive")
    run_cli(["simulate", "--preset", "ceiling4", "--out", out / "sim", "--presses", "0", "--robots", "2",
             "--duration-s", "3", "--seed", "9"])
    io.write_model(out / "calib.json", true_calib(io.read_model(out / "sim" / "truth.json", Truth)))
    return out


def test_track_usage_errors(drive: Path) -> None:
    base = ["track", "--rig", drive / "sim" / "rig.json", "--calib", drive / "calib.json", "-o", drive / "t.jsonl"]
    res = run_cli(base, expect=EXIT_USAGE)
    assert "exactly one source" in res.output
    res = run_cli([*base, "--from-log", drive / "sim" / "capture.log", "--interface", "virtual"], expect=EXIT_USAGE)
    assert "exactly one source" in res.output
    res = run_cli([*base, "--from-log", drive / "sim" / "capture.log", "--duration", "3"], expect=EXIT_USAGE)
    assert "--duration" in res.output
    assert not (drive / "t.jsonl").exists()


def test_track_needs_robots_and_matching_cameras(drive: Path, tmp_path: Path) -> None:
    rig = _rig(tmp_path, None)
    res = run_cli(["track", "--rig", rig, "--calib", drive / "calib.json", "--from-log",
                   drive / "sim" / "capture.log", "-o", tmp_path / "t.jsonl"], expect=EXIT_INVALID)
    assert "rig.json: robots:" in res.output and "Traceback" not in res.output
    bad = json.loads((drive / "calib.json").read_text())
    bad["cameras"] = bad["cameras"][:1]
    bad["cameras"][0]["camera_id"] = 77
    (tmp_path / "calib.json").write_text(json.dumps(bad))
    res = run_cli(["track", "--rig", drive / "sim" / "rig.json", "--calib", tmp_path / "calib.json",
                   "--from-log", drive / "sim" / "capture.log", "-o", tmp_path / "t.jsonl"], expect=EXIT_USAGE)
    assert "share no camera id" in res.output
    res = run_cli(["track", "--rig", drive / "sim" / "rig.json", "--calib", drive / "sim" / "rig.json",
                   "--from-log", drive / "sim" / "capture.log", "-o", tmp_path / "t.jsonl"], expect=EXIT_INVALID)
    assert "rig.json" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "t.jsonl").exists()


def test_missing_log_is_one_line(drive: Path, tmp_path: Path) -> None:
    res = run_cli(["track", "--rig", drive / "sim" / "rig.json", "--calib", drive / "calib.json",
                   "--from-log", tmp_path / "nope.log", "-o", tmp_path / "t.jsonl"], expect=EXIT_INVALID)
    assert "nope.log" in res.output and "Traceback" not in res.output
    assert not list(tmp_path.glob("*t.jsonl*"))  # no output, no temporary left behind


def test_simulate_rig_lists_the_robots_and_truth_their_paths(drive: Path) -> None:
    rig = io.read_model(drive / "sim" / "rig.json", Rig)
    truth = io.read_model(drive / "sim" / "truth.json", Truth)
    assert [r.name for r in rig.robots or []] == ["tb1", "tb2"] == [r.name for r in truth.robots or []]
    assert truth.presses == []
    for r in truth.robots or []:
        p = np.asarray(r.trajectory)
        assert np.allclose(np.diff(p[:, 0]), 0.01, atol=1e-5)  # 100 Hz
        speed = np.linalg.norm(np.diff(p[:, 1:3], axis=0), axis=1) / 0.01
        assert speed.max() <= 0.5 + 1e-6
        assert np.all(np.abs(p[:, 3]) <= np.pi + 1e-9)
    a, b = (np.asarray(r.trajectory)[:, 1:3] for r in truth.robots or [])
    assert np.linalg.norm(a - b, axis=1).min() > 0.4  # they never collide


def test_same_seed_same_cameras_whatever_presses_robots_duration(tmp_path: Path) -> None:
    runs = [["--presses", "3"], ["--presses", "0", "--robots", "2", "--duration-s", "2"],
            ["--presses", "2", "--robots", "1", "--duration-s", "9"]]
    cams, rigs = [], []
    for i, extra in enumerate(runs):
        run_cli(["simulate", "--preset", "ceiling4", "--out", tmp_path / str(i), "--seed", "21", *extra])
        cams.append(io.read_model(tmp_path / str(i) / "truth.json", Truth).cameras)
        rigs.append(io.read_model(tmp_path / str(i) / "rig.json", Rig).cameras)
    assert cams[0] == cams[1] == cams[2]
    assert rigs[0] == rigs[1] == rigs[2]
    # and the board data of a seed does not depend on the robots driving under it
    t2 = io.read_model(tmp_path / "2" / "truth.json", Truth)
    assert len(t2.presses) == 2


def test_presses_zero_needs_robots(tmp_path: Path) -> None:
    res = run_cli(["simulate", "--preset", "ceiling4", "--out", tmp_path / "s", "--presses", "0",
                   "--duration-s", "5"], expect=EXIT_USAGE)
    assert "--presses" in res.output and "--robots" in res.output
    res = run_cli(["simulate", "--preset", "ceiling4", "--out", tmp_path / "s", "--presses", "0",
                   "--robots", "1"], expect=EXIT_USAGE)
    assert "duration" in res.output


def test_filter_follows_a_turning_robot_and_fuses_two_cameras() -> None:
    """The EKF alone: LED sightings of a robot turning on a circle; two cameras' sightings (each
    with its sigma) give a smaller sigma than one."""
    offs = np.array([-0.06, 0.0, 0.09])
    f1 = RobotFilter(0.0, 0.5, 0.0, np.pi / 2, 0.005, 0.1)
    f2 = RobotFilter(0.0, 0.5, 0.0, np.pi / 2, 0.005, 0.1)
    rng = np.random.default_rng(0)
    w, R = 0.8, 0.5
    errs = []
    for k in range(1, 300):
        t = k * 0.01
        s = np.array([R * np.cos(w * t), R * np.sin(w * t), w * t + np.pi / 2])
        z = RobotFilter.led_positions(s, offs)
        for f, cams in ((f1, 1), (f2, 2)):
            f.predict(t)
            for _ in range(cams):
                f.update_leds(offs, z + rng.normal(0, 0.001, z.shape), np.full(3, 0.001))
        errs.append((np.hypot(*(f1.s[:2] - s[:2])), abs(wrap(f1.s[2] - s[2]))))
    e = np.array(errs[50:])
    # one sample alone: 1 mm per LED gives ~2.4 mm (2-D p95) and 0.53 deg sigma (1.04 deg p95) of
    # heading over the LEDs' 0.108 m rms offset; the filter must do better on this smooth turn
    assert np.percentile(e[:, 0], 95) < 0.002 and np.percentile(e[:, 1], 95) < np.radians(0.85)
    assert f2.P[0, 0] < 0.75 * f1.P[0, 0]


def test_udp_output_sends_every_line(drive: Path, tmp_path: Path) -> None:
    import socket

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5)
    port = rx.getsockname()[1]
    run_cli(["track", "--rig", drive / "sim" / "rig.json", "--calib", drive / "calib.json", "--from-log",
             drive / "sim" / "capture.log", "-o", tmp_path / "t.jsonl", "--udp", f"127.0.0.1:{port}"])
    lines = (tmp_path / "t.jsonl").read_bytes().splitlines()
    got = [rx.recv(65536) for _ in range(min(len(lines), 50))]
    assert lines and [json.loads(g) for g in got] == [json.loads(x) for x in lines[:len(got)]]
    res = run_cli(["track", "--rig", drive / "sim" / "rig.json", "--calib", drive / "calib.json", "--from-log",
                   drive / "sim" / "capture.log", "-o", tmp_path / "u.jsonl", "--udp", "nohost"], expect=EXIT_USAGE)
    assert "--udp" in res.output


def test_replay_on_a_terminal_shows_frames_and_poses(drive: Path) -> None:
    """A replay (an hour of 16 cameras takes minutes) counts its frames on stderr when it is a
    terminal; the pose lines still go to -o."""
    from tests.test_progress import _main_cwd, _pty_run
    out = drive / "tty.jsonl"
    code, text = _pty_run(["track", "--rig", str(drive / "sim" / "rig.json"), "--calib", str(drive / "calib.json"),
                           "--from-log", str(drive / "sim" / "capture.log"), "-o", str(out)], _main_cwd())
    assert code == 0, text
    lines = [s for s in text.split(b"\r") if s.startswith(b"\x1b[?25ltrack")]
    assert lines, text
    counts = [int(s.split()[1]) for s in lines]
    assert counts == sorted(counts) and counts[-1] > 0
    assert b" poses" in lines[-1] and b"s of log" in lines[-1]
    assert out.read_text().count("\n") > 0 and b"\"robot\"" not in text   # poses in the file only
