"""rig.json: the sample validates, and each kind of bad rig gives one clear line and exit 3."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest

from pixart_cli import io
from pixart_cli.errors import InvalidInput
from pixart_cli.models.rig import Rig
from tests.conftest import SAMPLES, run_cli

MINIMAL = {
    "schema_version": "pixart.rig/1",
    "can": {"base_id": 100, "bitrate": 1000000, "absent_rule": "y1023"},
    "image": {"width": 1024, "height": 768},
    "board": {"points_m": [[0, 0.12, 0], [0, 0, 0], [0.262, 0, 0], [0.262, 0.12, 0]],
              "blink": {"lead_s": 0.2, "on_s": 0.1, "off_s": 0.1}},
    "cameras": [
        {"name": "cam00", "camera_id": 0, "model": "eucm", "values": [0.01, 1.0, 1175, 1175, 512, 384],
         "pose_guess": {"value": [0.5, 0.5, 2.6, 3.1416, 0, 0], "sigma_m": 0.1, "sigma_rad": 0.2}}
    ],
}


def test_issue_example_rig_is_valid_with_defaults() -> None:
    rig = Rig.model_validate(MINIMAL)
    assert rig.sample_rate_hz == 100.0
    assert rig.cameras[0].values_sigma is None
    assert rig.cameras[0].pose_guess is not None
    assert rig.cameras[0].pose_guess.sigma_m3() == [0.1, 0.1, 0.1]
    assert rig.can_id_range() == (100, 101)


def test_sample_rig_is_the_four_camera_lab() -> None:
    rig = io.read_model(SAMPLES / "rig.json", Rig)
    assert [c.camera_id for c in rig.cameras] == [0, 1, 2, 3]
    # camera 2 is aligned with the world frame: looking down, rotation pi about x
    cam2 = rig.cameras[2]
    assert cam2.pose_guess is not None
    assert cam2.pose_guess.value[3:] == [3.1416, 0.0, 0.0]
    heights = {c.pose_guess.value[2] for c in rig.cameras if c.pose_guess}
    assert heights == {2.6}


@pytest.mark.parametrize("text,expected", [("0x64", 100), ("64", 100), ("0X100", 256), (100, 100)])
def test_base_id_accepts_int_and_hex_string(text: Any, expected: int) -> None:
    data = copy.deepcopy(MINIMAL)
    data["can"]["base_id"] = text
    assert Rig.model_validate(data).can.base_id == expected


def test_per_axis_sigmas_and_intrinsic_priors() -> None:
    data = copy.deepcopy(MINIMAL)
    data["cameras"][0]["pose_guess"]["sigma_m"] = [0.05, 0.05, 0.01]
    data["cameras"][0]["values_sigma"] = [None, None, 20, 20, 5, 5]
    rig = Rig.model_validate(data)
    assert rig.cameras[0].pose_guess.sigma_m3() == [0.05, 0.05, 0.01]  # type: ignore[union-attr]
    assert rig.cameras[0].values_sigma == [None, None, 20, 20, 5, 5]


def _mutate(fn) -> dict[str, Any]:  # type: ignore[no-untyped-def]
    data = copy.deepcopy(MINIMAL)
    fn(data)
    return data


def _del_board(d: dict[str, Any]) -> None:
    del d["cameras"][0]["values"]


BAD_RIGS: list[tuple[str, bytes, str]] = [
    ("missing_field", json.dumps(_mutate(_del_board)).encode(),
     "rig.json: cameras[0].values: missing required field"),
    ("wrong_count", json.dumps(_mutate(lambda d: d["cameras"][0].update(values=[1, 2, 3, 4, 5]))).encode(),
     "rig.json: cameras[0].values: expected 6 numbers for eucm, got 5"),
    ("nan", json.dumps(_mutate(lambda d: d["cameras"][0]["values"].__setitem__(2, float("nan")))).encode(),
     "rig.json: line "),
    ("unknown_key", json.dumps(_mutate(lambda d: d.update(colour="red"))).encode(),
     "rig.json: colour: unknown key"),
    ("not_json", b"{\"schema_version\": \"pixart.rig/1\",\n  cameras: []}", "rig.json: line 2 column"),
    ("empty", b"", "rig.json: empty file"),
    ("unknown_model", json.dumps(_mutate(lambda d: d["cameras"][0].update(model="fisheye9"))).encode(),
     "rig.json: cameras[0].model: unknown camera model 'fisheye9', choose one of"),
    ("bad_version", json.dumps(_mutate(lambda d: d.update(schema_version="pixart.rig/9"))).encode(),
     "rig.json: expected a pixart.rig/1 file, got pixart.rig/9"),
    ("bad_transform", json.dumps(_mutate(lambda d: d["cameras"][0]["pose_guess"].update(value=[1, 2]))).encode(),
     "rig.json: cameras[0].pose_guess.value: expected 3, 6, 7 or 12 numbers, got 2"),
    ("duplicate_id", json.dumps(_mutate(lambda d: d["cameras"].append(dict(d["cameras"][0], name="cam01")))).encode(),
     "rig.json: cameras[1].camera_id: duplicate camera id 0"),
    ("out_of_bounds", json.dumps(_mutate(lambda d: d["cameras"][0]["values"].__setitem__(0, 5))).encode(),
     "rig.json: cameras[0].values: eucm parameter alpha = 5 is outside [0, 1]"),
    ("negative_focal", json.dumps(_mutate(lambda d: d["cameras"][0]["values"].__setitem__(2, -5))).encode(),
     "rig.json: cameras[0].values: eucm parameter fu = -5 is outside"),
    ("reflection_pose", json.dumps(_mutate(lambda d: d["cameras"][0]["pose_guess"].update(
        value=[1, 0, 0, 0, 0, 1, 0, 0, 0, 0, -1, 0]))).encode(),
     "rig.json: cameras[0].pose_guess.value: "),
    ("zero_pose", json.dumps(_mutate(lambda d: d["cameras"][0]["pose_guess"].update(value=[0] * 12))).encode(),
     "rig.json: cameras[0].pose_guess.value: "),
    ("missing_can", json.dumps(_mutate(lambda d: d.pop("can"))).encode(), "rig.json: can: missing required field"),
    ("missing_board", json.dumps(_mutate(lambda d: d.pop("board"))).encode(), "rig.json: board: missing required field"),
    ("id_beyond_11_bits", json.dumps(_mutate(lambda d: d["cameras"][0].update(camera_id=1000))).encode(),
     "rig.json: cameras[0].camera_id: camera 1000 would use CAN id"),
    ("negative_prior_sigma", json.dumps(_mutate(lambda d: d["cameras"][0].update(values_sigma=[None, None, -1, 1, 1, 1]))).encode(),
     "rig.json: cameras[0].values_sigma: prior sigmas must be > 0"),
    ("string_for_number", json.dumps(_mutate(lambda d: d["image"].update(width="wide"))).encode(),
     "rig.json: image.width:"),
]


@pytest.mark.parametrize("name,content,expected", BAD_RIGS, ids=[b[0] for b in BAD_RIGS])
def test_bad_rig_gives_one_line_and_exit_3(tmp_path: Path, name: str, content: bytes, expected: str,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    Path("rig.json").write_bytes(content)
    with pytest.raises(InvalidInput) as err:
        io.read_model("rig.json", Rig)
    assert str(err.value).startswith(expected), str(err.value)
    assert "\n" not in str(err.value)
    # and through the CLI: exit 3, one line on stderr, no traceback
    result = run_cli(["validate", "rig.json"], expect=3)
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1, result.output
    assert lines[0].startswith("pixart validate: error: " + expected)
    assert "Traceback" not in result.output


def test_nan_message_explains_null(tmp_path: Path) -> None:
    path = tmp_path / "rig.json"
    path.write_text(json.dumps(_mutate(lambda d: d["cameras"][0]["values"].__setitem__(2, float("nan")))))
    with pytest.raises(InvalidInput, match="NaN and Infinity are not valid JSON"):
        io.read_model(path, Rig)
