"""``opencv`` export read back with cv2.FileStorage; projections through the read-back camera
(cv2.projectPoints of reference-frame points with the file's R, T) against the result's model."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from pixart_cli.stages import export
from tests.result_factory import HEIGHT, WIDTH, make_result, project


def read_opencv(path: Path) -> dict:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.isOpened(), path
    out = {k: fs.getNode(k).mat() for k in ("camera_matrix", "distortion_coefficients", "R", "T",
                                              "rvec", "camera_position")}
    out["name"] = fs.getNode("camera_name").string()
    out["width"] = int(fs.getNode("image_width").real())
    out["height"] = int(fs.getNode("image_height").real())
    out["extrinsics"] = fs.getNode("extrinsics").string()
    fs.release()
    return out


def view_points(cam, rng: np.random.Generator, n: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """Reference-frame points (n, 3) in front of ``cam`` that project inside its image under the
    result's model, and their camera-frame coordinates (n, 3)."""
    Xc = np.column_stack([rng.uniform(-0.5, 0.5, 4 * n), rng.uniform(-0.4, 0.4, 4 * n), np.ones(4 * n)])
    Xc *= rng.uniform(0.5, 2.5, (4 * n, 1))
    uv, ok = project(cam.model, cam.values, Xc)
    ok &= (uv[:, 0] >= 0) & (uv[:, 0] <= WIDTH - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= HEIGHT - 1)
    Xc = Xc[ok][:n]
    T = np.asarray(cam.T_ref_cam)
    return Xc @ T[:3, :3].T + T[:3, 3], Xc


def test_opencv_exact_models_round_trip(tmp_path: Path) -> None:
    result = make_result(("radtan", "pinhole", "radtan", "pinhole"))
    paths = export.run(result, "opencv", tmp_path)
    assert sorted(p.name for p in paths) == [f"cam0{i}.yaml" for i in range(4)]  # exact: no fit files
    rng = np.random.default_rng(1)
    for cam in result.cameras:
        f = read_opencv(tmp_path / f"{cam.name}.yaml")
        assert (f["name"], f["width"], f["height"]) == (cam.name, WIDTH, HEIGHT)
        assert "solvePnP" in f["extrinsics"]
        # R is a rotation and rvec is its Rodrigues vector
        assert np.allclose(f["R"] @ f["R"].T, np.eye(3), atol=1e-12)
        assert np.allclose(cv2.Rodrigues(f["rvec"])[0], f["R"], atol=1e-12)
        assert np.allclose(f["camera_position"].ravel(), np.asarray(cam.T_ref_cam)[:3, 3])
        X_ref, X_cam = view_points(cam, rng)
        assert len(X_ref) > 100
        uv_file, _ = cv2.projectPoints(X_ref, f["rvec"], f["T"], f["camera_matrix"],
                                       f["distortion_coefficients"])
        uv_true, _ = project(cam.model, cam.values, X_cam)
        # exact formats: only floating-point rounding separates the two (1e-6 px is far above it)
        assert np.abs(uv_file.reshape(-1, 2) - uv_true).max() < 1e-6
        # R, T map reference points into the camera frame
        assert np.allclose(X_ref @ f["R"].T + f["T"].ravel(), X_cam, atol=1e-9)


def test_opencv_eucm_is_fitted_and_reported(tmp_path: Path) -> None:
    result = make_result(("eucm", "eucm"))
    paths = export.run(result, "opencv", tmp_path)
    names = {p.name for p in paths}
    assert {"cam00.yaml", "cam00.fit.json", "cam01.yaml", "cam01.fit.json"} == names
    rng = np.random.default_rng(2)
    for cam in result.cameras:
        fit = json.loads((tmp_path / f"{cam.name}.fit.json").read_text())
        assert fit["source_model"] == "eucm" and fit["target_model"] == "radtan"
        assert 0 < fit["rms_px"] <= fit["max_px"] < 0.1  # alpha = 0.6 at ~45 deg: radtan fits well
        f = read_opencv(tmp_path / f"{cam.name}.yaml")
        text = (tmp_path / f"{cam.name}.yaml").read_text()
        assert "FITTED" in text and f"{fit['max_px']:.3g}" in text
        X_ref, X_cam = view_points(cam, rng)
        uv_file, _ = cv2.projectPoints(X_ref, f["rvec"], f["T"], f["camera_matrix"],
                                       f["distortion_coefficients"])
        err = np.linalg.norm(uv_file.reshape(-1, 2) - project("eucm", cam.values, X_cam)[0], axis=1)
        # the reported worst error is measured on an 8 px grid including the border; between grid
        # nodes the smooth error field can exceed it only marginally (5 %)
        assert err.max() <= fit["max_px"] * 1.05 + 1e-9
        assert err.max() > fit["max_px"] * 0.2  # and the figure is not a vacuous over-estimate


@pytest.mark.parametrize("model", ["ucm", "kb", "ds", "mei"])
def test_opencv_other_models_fit(tmp_path: Path, model: str) -> None:
    result = make_result((model,))
    export.run(result, "opencv", tmp_path)
    fit = json.loads((tmp_path / "cam00.fit.json").read_text())
    assert fit["success"] and fit["n_invalid"] == 0
    # from_pinhole start values are close to a pinhole, which radtan represents (near) exactly
    assert fit["max_px"] < 0.5
