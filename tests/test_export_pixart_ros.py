"""``pixart-ros`` export read with PyYAML (what rosparam uses) and run through a re-implementation
of the original pixart_camera_node's localisation (R = Rx(roll) Ry(pitch) Rz(yaw), pinhole K,
ray-plane intersection at robot_height)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from pixart_cli.export import stage as export
from tests.result_factory import HEIGHT, WIDTH, make_result, project


def rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def node_unproject(p: dict, uv: np.ndarray, robot_height: float) -> np.ndarray:
    """pixart_camera_node::unproject for pixels (N, 2) -> world points (N, 3)."""
    R = rx(p["roll"]) @ ry(p["pitch"]) @ rz(p["yaw"])
    K = np.array([[p["f_u"], p["gamma"], p["u0"]], [0, p["f_v"], p["v0"]], [0, 0, 1.0]])
    pp = np.linalg.inv(K) @ np.vstack([uv.T, np.ones(len(uv))])
    z_c = (robot_height - p["z"]) / (R[2] @ pp)
    return np.column_stack([p["x"] + z_c * (R[0] @ pp), p["y"] + z_c * (R[1] @ pp),
                            np.full(len(uv), robot_height)])


def plane_points(cam, h: float, rng: np.random.Generator, n: int = 300):
    """Points on z = h seen by ``cam`` inside its image: world (n, 3), pixels (n, 2)."""
    T = np.asarray(cam.T_ref_cam)
    c = T[:3, 3]
    X = np.column_stack([c[0] + rng.uniform(-1, 1, 6 * n), c[1] + rng.uniform(-1, 1, 6 * n),
                         np.full(6 * n, h)])
    Xc = (X - c) @ T[:3, :3]
    uv, ok = project(cam.model, cam.values, Xc)
    ok &= (uv[:, 0] >= 0) & (uv[:, 0] <= WIDTH - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= HEIGHT - 1)
    return X[ok][:n], uv[ok][:n]


def test_pixart_ros_localisation_exact_for_pinhole(tmp_path: Path) -> None:
    result = make_result(("pinhole",) * 4, camera_ids=[0, 1, 2, 13])
    paths = export.run(result, "pixart-ros", tmp_path)
    assert sorted(p.name for p in paths) == ["00.yaml", "01.yaml", "02.yaml", "13.yaml"]
    rng = np.random.default_rng(4)
    for cam, name in zip(result.cameras, ["00", "01", "02", "13"], strict=True):
        p = yaml.safe_load((tmp_path / f"{name}.yaml").read_text())
        assert p["id"] == cam.camera_id and p["name"] == cam.name
        T = np.asarray(cam.T_ref_cam)
        assert np.allclose([p["x"], p["y"], p["z"]], T[:3, 3]) and p["position"] == [p["x"], p["y"], p["z"]]
        assert np.allclose(Rotation.from_quat(p["quaternion"]).as_matrix(), T[:3, :3], atol=1e-12)
        assert np.allclose(Rotation.from_rotvec(p["rotation_vector"]).as_matrix(), T[:3, :3], atol=1e-12)
        assert np.allclose(p["T_world_cam"], T)
        X, uv = plane_points(cam, 0.45, rng)
        # exact model and pose: the node puts each pixel back on its world point (rounding only)
        assert np.abs(node_unproject(p, uv, 0.45) - X).max() < 1e-9


def test_pixart_ros_eucm_pinhole_fit_reported(tmp_path: Path) -> None:
    result = make_result(("eucm",))
    paths = export.run(result, "pixart-ros", tmp_path)
    assert {p.name for p in paths} == {"00.yaml", "00.fit.json"}
    fit = json.loads((tmp_path / "00.fit.json").read_text())
    p = yaml.safe_load((tmp_path / "00.yaml").read_text())
    assert fit["target_model"] == "pinhole" and p["fit_max_px"] == fit["max_px"]
    cam = result.cameras[0]
    X, uv = plane_points(cam, 0.45, np.random.default_rng(5))
    # the node's pinhole reprojects the true world points within the reported fit error
    R = rx(p["roll"]) @ ry(p["pitch"]) @ rz(p["yaw"])
    Xc = (X - [p["x"], p["y"], p["z"]]) @ R
    uv_node = np.column_stack([p["f_u"] * Xc[:, 0] / Xc[:, 2] + p["u0"],
                               p["f_v"] * Xc[:, 1] / Xc[:, 2] + p["v0"]])
    err = np.linalg.norm(uv_node - uv, axis=1)
    assert err.max() <= fit["max_px"] * 1.05 + 1e-9  # 5 %: see test_export_opencv
    # a pinhole cannot hold alpha = 0.6 at this field of view: the loss is reported, not hidden
    assert fit["max_px"] > 5
