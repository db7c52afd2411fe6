"""``opencv`` export read back with cv2.FileStorage; projections through the read-back camera
(cv2.projectPoints of reference-frame points with the file's R, T, or cv2.fisheye.projectPoints for
a kb camera) against the result's model."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from pixart_cli.export import stage as export
from tests.result_factory import FISHEYE_VALUES, HEIGHT, WIDTH, make_result, project


def read_opencv(path: Path) -> dict:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.isOpened(), path
    out = {k: fs.getNode(k).mat() for k in ("camera_matrix", "distortion_coefficients", "R", "T",
                                              "rvec", "camera_position")}
    out["name"] = fs.getNode("camera_name").string()
    out["width"] = int(fs.getNode("image_width").real())
    out["height"] = int(fs.getNode("image_height").real())
    out["extrinsics"] = fs.getNode("extrinsics").string()
    out["model"] = fs.getNode("model").string()  # "" when absent (every model but kb)
    out["distortion_model"] = fs.getNode("distortion_model").string()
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


@pytest.mark.parametrize("model", ["ucm", "ds", "mei"])
def test_opencv_other_models_fit(tmp_path: Path, model: str) -> None:
    result = make_result((model,))
    export.run(result, "opencv", tmp_path)
    fit = json.loads((tmp_path / "cam00.fit.json").read_text())
    assert fit["success"] and fit["n_invalid"] == 0
    # from_pinhole start values are close to a pinhole, which radtan represents (near) exactly
    assert fit["max_px"] < 0.5


def kb_formula(values: list[float], X: np.ndarray) -> np.ndarray:
    """Kannala-Brandt written out here (camera-frame points (N, 3), z > 0 -> pixels (N, 2)), a
    second, independent statement of the model the result's kb camera stands for."""
    fx, fy, cx, cy, k1, k2, k3, k4 = values
    r = np.hypot(X[:, 0], X[:, 1])
    th = np.arctan2(r, X[:, 2])
    th_d = th * (1 + k1 * th**2 + k2 * th**4 + k3 * th**6 + k4 * th**8)
    return np.column_stack([fx * th_d * X[:, 0] / r + cx, fy * th_d * X[:, 1] / r + cy])


@pytest.mark.parametrize("values", [None, FISHEYE_VALUES], ids=["default", "wide"])
def test_opencv_kb_is_exact_fisheye(tmp_path: Path, values: list[float] | None) -> None:
    result = make_result(("kb", "radtan", "kb"), values=None if values is None else {"kb": values})
    paths = export.run(result, "opencv", tmp_path)
    # exact for every camera: no fit files
    assert sorted(p.name for p in paths) == ["cam00.yaml", "cam01.yaml", "cam02.yaml"]
    rng = np.random.default_rng(4)
    for cam in result.cameras:
        f = read_opencv(tmp_path / f"{cam.name}.yaml")
        text = (tmp_path / f"{cam.name}.yaml").read_text()
        X_ref, X_cam = view_points(cam, rng)
        assert len(X_ref) > 100
        uv_true, ok = project(cam.model, cam.values, X_cam)
        assert ok.all()
        if cam.model == "radtan":  # unchanged: plumb_bob, no fisheye marker
            assert f["model"] == "" and f["distortion_model"] == "plumb_bob"
            assert f["distortion_coefficients"].shape == (1, 5)
            continue
        assert f["model"] == "fisheye" and f["distortion_model"] == "fisheye"
        assert "cv2.fisheye" in text and "intrinsics: exact" in text and "FITTED" not in text
        D = f["distortion_coefficients"]
        assert D.shape == (1, 4)
        K = f["camera_matrix"]
        fx, fy, cx, cy = cam.values[:4]
        assert np.array_equal(K, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]])  # written with full precision
        uv_file, _ = cv2.fisheye.projectPoints(X_ref.reshape(-1, 1, 3), f["rvec"], f["T"], K, D)
        uv_file = uv_file.reshape(-1, 2)
        # exact: rounding only (the pose round trip R, T adds ~1e-12 px), 1e-6 px is far above it
        assert np.abs(uv_file - uv_true).max() < 1e-6
        assert np.abs(kb_formula(list(cam.values), X_cam) - uv_true).max() < 1e-6
        if values is not None:
            # the wide lens is a real fisheye: a pinhole through K is pixels off (the default kb
            # values are from_pinhole's, a pinhole on purpose), so the check above is not vacuous
            uv_pin, _ = cv2.projectPoints(X_ref, f["rvec"], f["T"], K, np.zeros(5))
            assert np.abs(uv_pin.reshape(-1, 2) - uv_true).max() > 5.0


def test_opencv_kb_fit_reports_empty(tmp_path: Path) -> None:
    """run_with_fits makes no fit report for a kb camera (exact), but still one for eucm."""
    result = make_result(("kb", "eucm"), values={"kb": FISHEYE_VALUES})
    paths, fits = export.run_with_fits(result, "opencv", tmp_path)
    assert [r["camera"] for r in fits] == ["cam01"]
    assert not (tmp_path / "cam00.fit.json").exists() and (tmp_path / "cam01.fit.json") in paths
