"""Real data: the opencv-stereo chessboard pairs as a job with ``images`` blocks and ``radtan``,
against ``cv2.stereoCalibrate(flags=0)`` on the same detections (REFERENCE.md section 6)."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np
import pytest

# In the repository (tests/data/opencv-stereo/README.md: source and licence), so it runs in every clone.
DATA = Path(__file__).parent / "data" / "opencv-stereo"
NAMES = [f"{i:02d}.jpg" for i in range(1, 26)]


def _block(cam: str, chain: list[dict[str, Any]], prefix: str) -> dict[str, Any]:
    return {"type": "images", "camera": cam, "transform_chain": chain, "init": "none",
            "parameters": [], "object": {"type": "checkboard", "rows": 6, "cols": 9, "size": 1.0},
            "images": {"prefix": prefix, "names": NAMES}}


def stereo_job(prefix_dir: str) -> dict[str, Any]:
    """visgeom's stereo layout: camera 2's chain [{T_left_right, direct: false}, {board, direct: true}]."""
    start = [500.0, 500.0, 320.0, 256.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    return {
        "transformations": [{"name": "board", "global": False, "constant": False, "prior": False},
                            {"name": "T_left_right", "global": True, "constant": False, "prior": False}],
        "cameras": [{"name": "left", "type": "radtan", "constant": False, "value": start},
                    {"name": "right", "type": "radtan", "constant": False, "value": start}],
        "data": [_block("left", [{"name": "board", "direct": True}], f"{prefix_dir}/left"),
                 _block("right", [{"name": "T_left_right", "direct": False},
                                  {"name": "board", "direct": True}], f"{prefix_dir}/right")],
        "loss": "linear",
    }


@functools.cache
def opencv_stereo() -> tuple[float, list[np.ndarray], np.ndarray]:
    import cv2

    from pixart_cli.solve.images import detect

    obj = np.zeros((54, 3), np.float32)
    obj[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2)
    pts: dict[str, list[np.ndarray]] = {"left": [], "right": []}
    for n in NAMES:
        for cam in pts:
            g = cv2.imread(str(DATA / f"{cam}{n}"), cv2.IMREAD_GRAYSCALE)
            c, _ = detect(DATA / f"{cam}{n}", 6, 9)   # pixart's detections (window sized to the squares)
            assert c is not None
            pts[cam].append(c.reshape(-1, 1, 2).astype(np.float32))
    size = g.shape[::-1]
    op = [obj] * len(NAMES)
    _, K1, d1, _, _ = cv2.calibrateCamera(op, pts["left"], size, None, None)
    _, K2, d2, _, _ = cv2.calibrateCamera(op, pts["right"], size, None, None)
    rms, K1, d1, K2, d2, R, T, _, _ = cv2.stereoCalibrate(op, pts["left"], pts["right"], K1, d1, K2, d2,
                                                          size, flags=0)
    vals = [np.r_[K[0, 0], K[1, 1], K[0, 2], K[1, 2], d.ravel()[:5]] for K, d in ((K1, d1), (K2, d2))]
    T_right_left = np.eye(4)
    T_right_left[:3, :3], T_right_left[:3, 3] = R, T.ravel()
    return float(rms), vals, T_right_left


@pytest.mark.slow
def test_stereo_matches_opencv(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import shutil

    from pixart_cli.solve.stage import run
    from pixart_cli.solver import SolveOptions

    # a relative images.prefix resolves against the job folder (tmp_path), not the working directory;
    # paths in a job stay inside its folder, so the images are copied beside it
    shutil.copytree(DATA, tmp_path / "images")
    job = stereo_job("images")
    deep = tmp_path / "a" / "b" / "c" / "d" / "e" / "f"
    deep.mkdir(parents=True)
    monkeypatch.chdir(deep)   # from here the relative prefix points nowhere: only the job folder works
    res = run(job, tmp_path, options=SolveOptions(outlier_rejection=False, null_ratio=1e-12))
    rms_cv, vals_cv, T_rl = opencv_stereo()
    # same cost function on the same detections: the optimum RMS agrees to 1 % (both per point)
    assert res.rms_px is not None and abs(res.rms_px - rms_cv) < 0.01 * rms_cv
    for cam, ref in zip(res.cameras, vals_cv, strict=True):
        assert cam.image_width == 640 and cam.image_height == 512
        for j in range(9):   # fx fy cx cy k1 k2 p1 p2 k3 within their reported sigma
            assert cam.sigma[j] is not None
            assert abs(cam.values[j] - ref[j]) < cam.sigma[j], (cam.name, cam.params[j])
    T_left_right = np.asarray(res.cameras[1].T_ref_cam)
    base = np.linalg.norm(T_left_right[:3, 3])
    base_cv = np.linalg.norm(np.linalg.inv(T_rl)[:3, 3])
    sig = np.linalg.norm(res.cameras[1].position_sigma_m)   # type: ignore[arg-type]
    assert abs(base - base_cv) < sig
    assert np.allclose(np.linalg.inv(T_left_right), T_rl, atol=3 * sig)
    assert res.verdict.status == "accepted"


def visgeom_stereo_example(prefix: str) -> dict[str, Any]:
    """The layout of visgeom's data/calib_stereo_example.json (mono sequences per camera plus a
    stereo sequence, EUCM, visgeom's own keys and flags), pointed at the opencv-stereo images."""
    def block(cam: str, chain: list[dict[str, Any]], init: str, side: str, names: list[str]) -> dict[str, Any]:
        return {"type": "images", "camera": cam, "transform_chain": chain, "init": init,
                "object": {"type": "checkboard", "rows": 6, "cols": 9, "size": 0.025},
                "parameters": ["_check_extraction", "show_outliers", "_user_guided", "improve_detection"],
                "images": {"prefix": f"{prefix}/{side}", "names": names}}
    seq = [{"name": n, "global": False, "constant": False, "prior": False}
           for n in ("xiCamBoard1", "xiCamBoard2", "xiCamBoardStereo")]
    cam = {"type": "eucm", "constant": False, "value": [0.55, 1.2, 500, 500, 320, 256]}
    return {
        "transformations": [*seq, {"name": "xiCam12", "global": True, "constant": False, "prior": True,
                                   "value": [0, -0.3, 0, 0, 0, 0]}],
        "cameras": [{"name": "camera1", **cam}, {"name": "camera2", **cam}],
        "data": [
            block("camera1", [{"name": "xiCamBoardStereo", "direct": True}], "xiCamBoardStereo", "left", NAMES[:15]),
            block("camera2", [{"name": "xiCam12", "direct": False}, {"name": "xiCamBoardStereo", "direct": True}],
                  "none", "right", NAMES[:15]),
            block("camera1", [{"name": "xiCamBoard1", "direct": True}], "xiCamBoard1", "left", NAMES[15:]),
            block("camera2", [{"name": "xiCamBoard2", "direct": True}], "xiCamBoard2", "right", NAMES[15:]),
        ],
    }


@pytest.mark.slow
def test_visgeom_stereo_example_layout(tmp_path: Path) -> None:
    """visgeom's own stereo job layout loads unchanged (three sequences, two of them mono) and the
    baseline agrees with OpenCV's (a different lens model: within 1 %)."""
    import json

    from tests.conftest import run_cli

    (tmp_path / "job.json").write_text(json.dumps(visgeom_stereo_example(str(DATA))))
    run_cli(["validate", tmp_path / "job.json"])
    run_cli(["solve", tmp_path / "job.json", "-o", tmp_path / "r.json"])
    res = json.loads((tmp_path / "r.json").read_text())
    assert res["verdict"]["status"] == "accepted" and res["rms_px"] < 0.3
    _, _, T_rl = opencv_stereo()
    base_cv = 0.025 * np.linalg.norm(T_rl[:3, 3])   # OpenCV ran in squares; this job in metres
    base = np.linalg.norm(np.asarray(res["cameras"][1]["T_ref_cam"])[:3, 3])
    assert abs(base - base_cv) < 0.01 * base_cv


@pytest.mark.parametrize("sigma", ["0", "5"])
def test_cli_outlier_sigma_on_stereo(tmp_path: Path, sigma: str) -> None:
    """From the command line: ``pixart solve stereo_job.json --outlier-sigma 0`` is the plain
    least-squares fit and matches ``cv2.stereoCalibrate(flags=0)`` to 1 % RMS with nothing rejected
    (issue 11 item 7). With the default threshold (5 studentized sigmas) the real corners, whose
    residuals are close to but not exactly Gaussian, lose a handful of corners (measured 8 of 2,700,
    RMS 1.6 % lower); the number rejected is in the summary line and per camera in result.json.
    Measured with --outlier-sigma 0: RMS equal to OpenCV's to 2e-9 relative."""
    import json
    import shutil

    from tests.conftest import run_cli

    shutil.copytree(DATA, tmp_path / "images")      # the job's images beside the job
    (tmp_path / "stereo_job.json").write_text(json.dumps(stereo_job("images")))
    out = tmp_path / "r.json"
    res = run_cli(["solve", tmp_path / "stereo_job.json", "-o", out, "--outlier-sigma", sigma])
    r = json.loads(out.read_text())
    rms_cv, _, _ = opencv_stereo()
    rejected = sum(c["n_outliers"] for c in r["cameras"])
    assert f"{rejected} outliers rejected" in res.stderr
    if sigma == "0":
        assert rejected == 0 and r["n_points"] == 2 * 25 * 54 and "(rejection off)" in res.stderr
        assert abs(r["rms_px"] - rms_cv) < 0.01 * rms_cv, (r["rms_px"], rms_cv)
        print(f"FIGURE stereo_rms: RMS {r['rms_px']:.4f} px, cv2.stereoCalibrate(flags=0) {rms_cv:.4f} px")
    else:
        # at most 0.5 % of the corners, each camera its share; removing them lowers the RMS a little
        assert 0 < rejected <= 0.005 * 2700 and "(> 5 sigma)" in res.stderr
        assert all(c["n_outliers"] <= 0.005 * 1350 for c in r["cameras"])
        assert 0.95 * rms_cv < r["rms_px"] < rms_cv
        print(f"FIGURE stereo_rejected: {rejected} of 2,700 corners, RMS {r['rms_px']:.4f} px")
