"""Checks at the first stage that can see a mistake (issue 12): rig pose guesses (validate, job),
ids that map to no rig camera (capture), cameras without points (filter) or without a complete
observation (merge). One line each, with the fix."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pixart_cli import geometry
from pixart_cli.models.rig import Rig
from tests.conftest import run_cli

SAMPLE_RIG = Path(__file__).resolve().parent.parent / "samples" / "rig.json"


def _rig() -> dict[str, Any]:
    return json.loads(SAMPLE_RIG.read_text())


def _problems(raw: dict[str, Any]) -> tuple[list[str], list[str]]:
    return Rig.model_validate(raw).pose_guess_problems()


def test_sample_rig_has_no_problem() -> None:
    assert _problems(_rig()) == ([], [])


def test_degrees_millimetres_and_copies_are_errors() -> None:
    raw = _rig()
    raw["cameras"][0]["pose_guess"]["value"] = [0, 0, 2.6, 0, -180, 0]
    raw["cameras"][1]["pose_guess"]["value"] = [1000, 0, 2600, 2.2214, -2.2214, 0]
    raw["cameras"][3]["pose_guess"]["value"] = list(raw["cameras"][2]["pose_guess"]["value"])
    errors, _ = _problems(raw)
    assert len(errors) == 3
    assert "cam00" in errors[0] and "degrees" in errors[0]
    assert "cam01" in errors[1] and "millimetres" in errors[1]
    assert "cam03" in errors[2] and "cam02" in errors[2] and "same position" in errors[2]


@pytest.mark.parametrize(("tilt_deg", "warned"), [(0, False), (55, False), (65, True), (180, True)])
def test_camera_not_looking_at_the_floor_is_warned(tilt_deg: float, warned: bool) -> None:
    raw = _rig()
    # cam00 looks straight down (rotation pi about y); tilt it further about x
    R = geometry.rotvec_to_matrix([math.radians(tilt_deg), 0, 0]) @ geometry.rotvec_to_matrix([0, math.pi, 0])
    T = geometry.rt_to_T([0, 0, 2.6, *geometry.matrix_to_rotvec(R)])
    raw["cameras"][0]["pose_guess"]["value"] = geometry.format_transform(T, 6)
    errors, warnings = _problems(raw)
    assert not errors
    assert bool(warnings) == warned
    if warned:
        assert f"{tilt_deg:.0f} deg away from straight down" in warnings[0] and "T_cam_ref" in warnings[0]


def test_validate_and_job_refuse_degrees(tmp_path: Path) -> None:
    raw = _rig()
    raw["cameras"][2]["pose_guess"]["value"] = [1, 1, 2.6, 180, 0, 0]
    rp = tmp_path / "rig.json"
    rp.write_text(json.dumps(raw))
    out = run_cli(["validate", rp], expect=3)
    lines = out.output.strip().splitlines()
    assert len(lines) == 1 and "rig.json" in lines[0] and "cam02" in lines[0] and "radians" in lines[0]
    sets = tmp_path / "sets.json"
    sets.write_text(json.dumps({"schema_version": "pixart.sets/1", "n_points": 4, "presses": [],
                                "observations": []}))
    out = run_cli(["job", "--rig", rp, sets, "-o", tmp_path / "job.json"], expect=3)
    assert "degrees" in out.output
    assert not (tmp_path / "job.json").exists()


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("sim")
    run_cli(["simulate", "--preset", "ceiling4", "--out", d, "--presses", "12", "--seed", "1"])
    return d


def _write(tmp: Path, raw: dict[str, Any]) -> Path:
    p = tmp / "rig.json"
    p.write_text(json.dumps(raw))
    return p


def test_capture_with_wrong_camera_ids_exits_3_with_the_fit(sim: Path, tmp_path: Path) -> None:
    raw = json.loads((sim / "rig.json").read_text())
    for c in raw["cameras"]:
        c["camera_id"] += 20   # the bus has 0..3
    out = run_cli(["capture", "--rig", _write(tmp_path, raw), "--from-log", sim / "capture.log",
                   "-o", tmp_path / "cap.jsonl"], expect=3)
    err = [ln for ln in out.output.splitlines() if "error:" in ln]
    assert len(err) == 1
    assert "camera_ids [0, 1, 2, 3]" in err[0] and "0x64+2*3" in err[0]
    assert (tmp_path / "cap.jsonl").exists()   # kept for inspection


def test_capture_of_the_right_rig_exits_0(sim: Path, tmp_path: Path) -> None:
    run_cli(["capture", "--rig", sim / "rig.json", "--from-log", sim / "capture.log", "-o", tmp_path / "c.jsonl"])


def test_filter_and_merge_name_a_camera_without_data(sim: Path, tmp_path: Path) -> None:
    raw = json.loads((sim / "rig.json").read_text())
    ghost = copy.deepcopy(raw["cameras"][0])
    ghost.update(name="cam09", camera_id=9)
    ghost["pose_guess"]["value"] = [3.0, 3.0, 2.6, 0.0, -3.1416, 0.0]
    raw["cameras"].append(ghost)
    rp = _write(tmp_path, raw)
    run_cli(["capture", "--rig", rp, "--from-log", sim / "capture.log", "-o", tmp_path / "cap.jsonl"])
    out = run_cli(["filter", "--rig", rp, tmp_path / "cap.jsonl", "-o", tmp_path / "blinks.json"])
    msgs = [ln for ln in out.output.splitlines() if "cam09" in ln and "WARNING" in ln]
    assert len(msgs) == 1 and "sent no frame" in msgs[0] and "camera_id" in msgs[0]
    out = run_cli(["merge", "--rig", rp, tmp_path / "blinks.json", "-o", tmp_path / "sets.json"])
    msgs = [ln for ln in out.output.splitlines() if "no complete observation" in ln]
    assert len(msgs) == 1 and "cam09" in msgs[0]   # the cameras that saw the board are not named


def _shift_x(src: Path, dst: Path, ids: tuple[str, ...], dx: int) -> int:
    """Copy a candump log shifting x of every present point of the CAN ids ``ids`` by ``dx``;
    returns how many points were shifted."""
    n = 0
    with src.open() as fin, dst.open("w") as fout:
        for line in fin:
            t, bus, frame = line.split()
            cid, data = frame.split("#")
            if cid in ids and len(data) == 16:
                v = [int(data[i:i + 4], 16) for i in range(0, 16, 4)]
                for k in (0, 2):
                    if v[k + 1] != 1023:
                        v[k] = min(v[k] + dx, 65535)
                        n += 1
                line = f"{t} {bus} {cid}#{''.join(f'{x:04X}' for x in v)}\n"
            fout.write(line)
    return n


def test_points_off_the_sensor_are_counted_and_rejected_at_capture(sim: Path, tmp_path: Path) -> None:
    # every x of cam00 (ids 0x64, 0x65) shifted by +1100 px: on a 1024-px sensor every shifted
    # point is off it (x >= 1100)
    n = _shift_x(sim / "capture.log", tmp_path / "shift.log", ("064", "065"), 1100)
    assert n > 0
    out = run_cli(["capture", "--rig", sim / "rig.json", "--from-log", tmp_path / "shift.log",
                   "-o", tmp_path / "cap.jsonl"])
    trailer = json.loads((tmp_path / "cap.jsonl").read_text().splitlines()[-1])
    cams = {c["name"]: c for c in trailer["cameras"]}
    assert cams["cam00"]["out_of_image"] == n and cams["cam00"]["points"] == 0
    assert all(c["out_of_image"] == 0 for name, c in cams.items() if name != "cam00")
    assert f"points off the image (rejected): cam00 {n}" in out.output


def test_principal_point_off_the_sensor_is_gated() -> None:
    from pixart_cli.models.result import ResultCamera
    from pixart_cli.solve import gates

    def cam(u0: float) -> ResultCamera:
        return ResultCamera(name="cam00", camera_id=0, model="eucm",
                            params=["alpha", "beta", "fu", "fv", "u0", "v0"],
                            values=[0.5, 1.0, 1175, 1175, u0, 384], sigma=[None] * 6, image_width=1024,
                            image_height=768, T_ref_cam=np.eye(4).tolist(), rms_px=0.2, n_observations=9)

    (g,) = gates.principal_point_gates([cam(1587.9)], {})
    assert not g.passed and abs(g.value - 563.9) < 1e-6 and "off its 1024 x 768 sensor" in g.detail
    (g,) = gates.principal_point_gates([cam(520.0)], {})
    assert g.passed and g.value == 0


def test_silent_camera_beside_a_heartbeat_is_a_dead_camera_not_a_wrong_id(sim: Path, tmp_path: Path) -> None:
    """cam03 (ids 0x6a, 0x6b) silent while a node's heartbeat (0x700, far above the camera ids)
    speaks as often as a tenth of a camera: capture exits 0 (a dead camera, named in the summary),
    not 3 with 'set cam03 camera_id 846'. A camera numbered just past the rig's (both ids of a
    pair, 0x6c and 0x6d) is still the wrong-camera_id fix."""
    from pixart_cli.capture.ids import partial_mismatch
    from pixart_cli.formats.capture import read_capture

    lines = [ln for ln in (sim / "capture.log").read_text().splitlines(keepends=True)
             if " 06A#" not in ln and " 06B#" not in ln]
    beat = [f"{ln.split()[0]} {ln.split()[1]} 700#05\n" for ln in lines[::20]]
    log = tmp_path / "hb.log"
    log.write_text("".join(ln + (beat[k // 20] if k % 20 == 0 else "") for k, ln in enumerate(lines)))
    out = run_cli(["capture", "--rig", sim / "rig.json", "--from-log", log, "-o", tmp_path / "c.json"])
    assert "never seen: cam03" in out.output and "846" not in out.output
    tr = read_capture(tmp_path / "c.json")[0].trailer
    assert tr is not None and tr.unknown_ids == {"700": len(beat)}
    rig = Rig.model_validate_json((sim / "rig.json").read_text())
    n = len(beat)
    assert n >= 0.1 * max(c.frames for c in tr.cameras)   # loud enough to count, were it a camera
    for ids in ({"700": n, "701": n}, {"6C": 2 * n}, {"6D": 2 * n}):
        # far above the rig's ids, or one id without its pair: no camera
        msg = partial_mismatch(tr.model_copy(update={"unknown_ids": ids}), rig)
        assert msg is None, (ids, msg)
    msg = partial_mismatch(tr.model_copy(update={"unknown_ids": {"6C": n, "6D": n}}), rig)
    assert msg is not None and "fix: set cam03 camera_id 4" in msg and "0x6c, 0x6d" in msg
