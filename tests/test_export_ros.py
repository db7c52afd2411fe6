"""``ros`` export read back with the consumers' parsers: camera_info by Debian's
camera_calibration_parsers (C++ parser, run by the system python3), the launch file by an XML
parser, the transforms YAML by PyYAML; projections checked against the result's model."""

from __future__ import annotations

import json
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from pixart_cli.export import stage as export
from tests.result_factory import FISHEYE_VALUES, make_result, project
from tests.test_export_opencv import kb_formula, view_points

SYSTEM_PYTHON = "/usr/bin/python3"

READER = """
import json, sys
import camera_calibration_parsers as ccp
out = {}
for path in sys.argv[1:]:
    name, ci = ccp.readCalibration(path)
    out[path] = {"name": name, "width": ci.width, "height": ci.height, "model": ci.distortion_model,
                 "K": list(ci.K), "D": list(ci.D), "R": list(ci.R), "P": list(ci.P)}
print(json.dumps(out))
"""


def _parser_available() -> str | None:
    if not Path(SYSTEM_PYTHON).exists():
        return f"{SYSTEM_PYTHON} not found"
    proc = subprocess.run([SYSTEM_PYTHON, "-c", "import camera_calibration_parsers"],
                          capture_output=True, text=True, timeout=60)
    if proc.returncode:
        return ("camera_calibration_parsers cannot be imported by the system python3 (apt package "
                f"python3-camera-calibration-parsers): {proc.stderr.strip().splitlines()[-1:]}")
    return None


def read_camera_info(paths: list[Path]) -> dict[str, dict]:
    reason = _parser_available()
    if reason:
        pytest.skip(reason)
    proc = subprocess.run([SYSTEM_PYTHON, "-c", READER, *map(str, paths)], capture_output=True,
                          text=True, timeout=120, check=True)
    return {Path(k).name: v for k, v in json.loads(proc.stdout).items()}


def launch_transforms(path: Path) -> dict[str, tuple[str, np.ndarray]]:
    """child frame -> (parent frame, T_parent_child (4, 4)) from static_transform_publisher args."""
    out = {}
    root = ET.parse(path).getroot()
    assert root.tag == "launch"
    for node in root.iter("node"):
        assert node.get("pkg") == "tf2_ros" and node.get("type") == "static_transform_publisher"
        args = node.get("args", "").split()
        assert len(args) == 9
        x, y, z, qx, qy, qz, qw = map(float, args[:7])
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat([qx, qy, qz, qw]).as_matrix()
        T[:3, 3] = [x, y, z]
        out[args[8]] = (args[7], T)
    return out


@pytest.mark.parametrize("models", [("radtan", "pinhole", "radtan"), ("eucm", "eucm")])
def test_ros_camera_info_and_transforms(tmp_path: Path, models: tuple[str, ...]) -> None:
    result = make_result(models)
    paths = export.run(result, "ros", tmp_path)
    yamls = [tmp_path / f"{c.name}.yaml" for c in result.cameras]
    assert set(yamls) | {tmp_path / "transforms.launch", tmp_path / "transforms.yaml"} <= set(paths)
    infos = read_camera_info(yamls)
    tfs = launch_transforms(tmp_path / "transforms.launch")
    plain = yaml.safe_load((tmp_path / "transforms.yaml").read_text())
    rng = np.random.default_rng(3)
    for cam in result.cameras:
        ci = infos[f"{cam.name}.yaml"]
        assert (ci["name"], ci["width"], ci["height"], ci["model"]) == (cam.name, 1024, 768, "plumb_bob")
        K = np.asarray(ci["K"]).reshape(3, 3)
        assert np.allclose(np.asarray(ci["R"]).reshape(3, 3), np.eye(3))
        assert np.allclose(np.asarray(ci["P"]).reshape(3, 4), np.hstack([K, np.zeros((3, 1))]))
        # the camera's pose from the launch file and from the plain YAML agree with the result
        parent, T_ref_cam = tfs[cam.name]
        assert parent == plain["frame_id"] == "world"
        entry = next(e for e in plain["transforms"] if e["child_frame_id"] == cam.name)
        q = [entry["rotation"][k] for k in "xyzw"]
        t = [entry["translation"][k] for k in "xyz"]
        assert np.allclose(Rotation.from_quat(q).as_matrix(), T_ref_cam[:3, :3], atol=1e-12)
        assert np.allclose(t, T_ref_cam[:3, 3])
        # project reference points through the read-back camera_info and transform
        X_ref, X_cam = view_points(cam, rng)
        T_cam_ref = np.linalg.inv(T_ref_cam)
        rvec = cv2.Rodrigues(T_cam_ref[:3, :3])[0]
        uv_ros, _ = cv2.projectPoints(X_ref, rvec, T_cam_ref[:3, 3], K, np.asarray(ci["D"]))
        err = np.linalg.norm(uv_ros.reshape(-1, 2) - project(cam.model, cam.values, X_cam)[0], axis=1)
        if cam.model in ("radtan", "pinhole"):
            assert not (tmp_path / f"{cam.name}.fit.json").exists()
            assert err.max() < 1e-6  # exact: rounding only (numbers are written with repr)
        else:
            fit = json.loads((tmp_path / f"{cam.name}.fit.json").read_text())
            assert err.max() <= fit["max_px"] * 1.05 + 1e-9  # 5 %: see test_export_opencv


def test_ros_kb_is_exact_equidistant(tmp_path: Path) -> None:
    """A kb camera becomes ``distortion_model: equidistant`` with D = k1 k2 k3 k4, unfitted; the
    parser's K, D through cv2.fisheye (the model image_geometry uses for equidistant) reproduce
    the result's kb projection; the radtan camera beside it stays plumb_bob."""
    result = make_result(("kb", "radtan"), values={"kb": FISHEYE_VALUES})
    paths, fits = export.run_with_fits(result, "ros", tmp_path)
    assert fits == [] and not any(p.name.endswith(".fit.json") for p in paths)
    infos = read_camera_info([tmp_path / "cam00.yaml", tmp_path / "cam01.yaml"])
    assert infos["cam01.yaml"]["model"] == "plumb_bob" and len(infos["cam01.yaml"]["D"]) == 5
    ci = infos["cam00.yaml"]
    assert (ci["name"], ci["width"], ci["height"], ci["model"]) == ("cam00", 1024, 768, "equidistant")
    assert ci["D"] == FISHEYE_VALUES[4:]  # full precision through the C++ parser
    text = (tmp_path / "cam00.yaml").read_text()
    assert "intrinsics: exact" in text and "FITTED" not in text
    K = np.asarray(ci["K"]).reshape(3, 3)
    assert np.allclose(np.asarray(ci["P"]).reshape(3, 4), np.hstack([K, np.zeros((3, 1))]))
    cam = result.cameras[0]
    _, T_ref_cam = launch_transforms(tmp_path / "transforms.launch")["cam00"]
    X_ref, X_cam = view_points(cam, np.random.default_rng(5))
    assert len(X_ref) > 100
    T_cam_ref = np.linalg.inv(T_ref_cam)
    rvec = cv2.Rodrigues(T_cam_ref[:3, :3])[0]
    uv_ros, _ = cv2.fisheye.projectPoints(X_ref.reshape(-1, 1, 3), rvec, np.ascontiguousarray(T_cam_ref[:3, 3]),
                                          K, np.asarray(ci["D"]).reshape(1, 4))
    uv_true, ok = project("kb", cam.values, X_cam)
    assert ok.all()
    # exact: rounding only (numbers written with repr; the pose goes through a quaternion, ~1e-10 px)
    assert np.abs(uv_ros.reshape(-1, 2) - uv_true).max() < 1e-6
    assert np.abs(kb_formula(list(cam.values), X_cam) - uv_true).max() < 1e-6
