"""localize on constructed observations: LEDs at known places projected by known cameras."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import orjson
import pytest
from scipy.spatial.transform import Rotation

from pixart_cli import __version__, cameras, io
from pixart_cli.formats.capture import CaptureWriter
from pixart_cli.localize import stage as localize
from pixart_cli.models.base import Provenance
from pixart_cli.models.blinks import BlinkRecord, Blinks
from pixart_cli.models.capture import CaptureHeader, CaptureTrailer
from pixart_cli.models.points import Points
from pixart_cli.models.result import Convergence, Result, ResultCamera, Verdict
from tests.conftest import SAMPLES, run_cli

VALUES = [0.55, 1.05, 1200.0, 1200.0, 512.0, 384.0]


def sample_result(shift: dict[str, list[float]] | None = None) -> Result:
    """A calibration with samples/rig.json's guessed poses (optionally some cameras shifted, m)."""
    rig = orjson.loads((SAMPLES / "rig.json").read_bytes())
    cams = []
    for c in rig["cameras"]:
        v = c["pose_guess"]["value"]
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(v[3:]).as_matrix()
        T[:3, 3] = np.add(v[:3], (shift or {}).get(c["name"], [0, 0, 0]))
        cams.append(ResultCamera(name=c["name"], camera_id=c["camera_id"], model="eucm",
                                 values=VALUES, sigma=[None] * 6, T_ref_cam=T.tolist(), rms_px=0.2,
                                 n_observations=10))
    return Result(schema_version="pixart.result/1", reference_frame="rig", rms_px=0.2,
                  verdict=Verdict(status="accepted"), cameras=cams,
                  convergence=Convergence(success=True, status="converged"),
                  provenance=Provenance(tool_version=__version__))


def project(calib: Result, X: np.ndarray) -> dict[int, np.ndarray | None]:
    """camera id -> pixel of reference point X (None when outside the image or behind)."""
    out: dict[int, np.ndarray | None] = {}
    for cam in calib.cameras:
        T = np.asarray(cam.T_ref_cam)
        Xc = (X - T[:3, 3]) @ T[:3, :3]
        uv, ok = cameras.get(cam.model).project(np.asarray(cam.values), Xc[None])
        inside = ok[0] and 0 <= uv[0, 0] <= 1023 and 0 <= uv[0, 1] <= 767
        out[cam.camera_id] = uv[0] if inside else None  # type: ignore[index]
    return out


def leds(n: int, seed: int = 0) -> np.ndarray:
    """LED positions (n, 3) m: over the square, at board-ish heights 0.3-0.6 m."""
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-0.2, 1.2, n), rng.uniform(-0.2, 1.2, n),
                            rng.uniform(0.3, 0.6, n)])


def blinks_of(calib: Result, X: np.ndarray, noise_px: float, seed: int = 1) -> Blinks:
    rng = np.random.default_rng(seed)
    recs = []
    for k, x in enumerate(X):
        for cid, uv in project(calib, x).items():
            if uv is None:
                continue
            u, v = uv + rng.normal(0, noise_px, 2)
            recs.append(BlinkRecord(camera_id=cid, t_start_s=1000 + 0.2 * k + 0.001 * cid,
                                    t_end_s=1000 + 0.2 * k + 0.09, n_samples=9, u=u, v=v,
                                    spread_px=noise_px, stderr_px=noise_px / 3))
    return Blinks(schema_version="pixart.blinks/1", session="t", blinks=recs)


def test_exact_observations_triangulate_to_the_truth(tmp_path: Path) -> None:
    calib = sample_result()
    X = leds(60)
    path = tmp_path / "blinks.json"
    io.write_model(path, blinks_of(calib, X, 0.0))
    pts = localize.run(str(path), calib, height_m=0.45)
    assert pts.kind == "blinks" and len(pts.points) > 40
    tri = [p for p in pts.points if p.method == "triangulated"]
    assert len(tri) > 10 and pts.summary["n_triangulated"] == len(tri)
    for p in pts.points:
        k = int(round((p.t_s - 1000) / 0.2))
        if p.method == "triangulated":
            # noise-free rays meet at the LED: 1e-6 m covers the unproject round trip
            assert np.linalg.norm(np.subtract(p.xyz_m, X[k])) < 1e-5
            assert p.spread_mm is not None and p.spread_mm < 1e-3
        else:
            # one camera: on the plane, along the true ray; off by (0.45 - z) * tan(angle)
            assert p.xyz_m[2] == pytest.approx(0.45)
    assert pts.summary["spread_mm"]["p95"] < 1e-3


def test_noise_gives_mm_errors_and_a_moved_camera_shows_in_the_spread(tmp_path: Path) -> None:
    true = sample_result()
    X = leds(80, seed=4)
    path = tmp_path / "blinks.json"
    # 0.15 px on averaged blinks; at ~2.2 m and f = 1200 px one pixel is ~1.8 mm on the ray
    io.write_model(path, blinks_of(true, X, 0.15, seed=5))
    good = localize.run(str(path), true)
    errs = [np.linalg.norm(np.subtract(p.xyz_m, X[int(round((p.t_s - 1000) / 0.2))]))
            for p in good.points if p.method == "triangulated"]
    # pixel noise 0.15 px ~ 0.3 mm across the ray, depth error amplified ~2-3x by the 25-50 deg
    # ray angles: the truth lies within 3 mm
    assert len(errs) > 10 and max(errs) < 3e-3
    assert good.summary["spread_mm"]["median"] < 1.0
    bad = localize.run(str(path), sample_result(shift={"cam02": [0.02, 0.0, 0.0]}))
    # a 2 cm error of one camera leaves its rays passing ~cm from the others'
    assert bad.summary["spread_mm"]["median"] > 5 * good.summary["spread_mm"]["median"]
    pairs = bad.summary["pairs"]
    with_02 = [v["median_mm"] for k, v in pairs.items() if "cam02" in k]
    without = [v["median_mm"] for k, v in pairs.items() if "cam02" not in k]
    # a shift along a pair's baseline stays in the epipolar plane and only moves the depth, so one
    # of cam02's pairs (cam02-cam03, baseline along x) cannot see it: two of three pairs must
    assert sorted(with_02)[1] > 3.0 and max(without) < 1.0


def test_capture_samples_within_half_a_period_are_one_led(tmp_path: Path) -> None:
    calib = sample_result()
    X = leds(20, seed=7)
    header = CaptureHeader(schema_version="pixart.capture/1", type="header", source={"kind": "test"},
                           base_id=100, tool_version=__version__)
    path = tmp_path / "raw.json"
    cols: dict[str, list] = {k: [] for k in ("t_s", "can_id", "dlc", "data", "camera_id", "slot",
                                             "xa", "ya", "xb", "yb")}
    for k, x in enumerate(X):
        for rep in range(3):  # three samples 10 ms apart; cameras 1 ms apart (< half a period)
            for cid, uv in project(calib, x).items():
                if uv is None:
                    continue
                cols["t_s"].append(2000 + 0.2 * k + 0.01 * rep + 0.001 * cid)
                cols["can_id"].append(100 + 2 * cid)
                cols["dlc"].append(8)
                cols["data"].append("00" * 8)
                cols["camera_id"].append(cid)
                cols["slot"].append(0)
                cols["xa"].append(int(round(uv[0])))
                cols["ya"].append(int(round(uv[1])))
                cols["xb"].append(None)
                cols["yb"].append(None)
    with CaptureWriter(path, header, fsync=False) as w:
        w.write_chunk(cols)
        w.write_trailer(CaptureTrailer(type="trailer", frames=len(cols["t_s"])))
    pts = localize.run(str(path), calib)
    assert pts.kind == "capture"
    assert len(pts.points) == 3 * sum(any(v is not None for v in project(calib, x).values())
                                      for x in X)
    for p in pts.points:
        n_seen = sum(v is not None for v in project(calib, X[int(round((p.t_s - 2000) / 0.2 - 0.1))]).values())
        assert len(p.cameras) == n_seen
        if p.method == "triangulated":
            # integer pixels: +-0.5 px rounding, ~1 mm across the ray, a few mm in depth
            assert np.linalg.norm(np.subtract(p.xyz_m, X[int(round((p.t_s - 2000) / 0.2 - 0.1))])) < 0.01


def test_cli_writes_points_and_rejects_other_files(tmp_path: Path) -> None:
    calib = sample_result()
    io.write_model(tmp_path / "result.json", calib)
    io.write_model(tmp_path / "blinks.json", blinks_of(calib, leds(10), 0.1))
    out = tmp_path / "points.json"
    res = run_cli(["localize", tmp_path / "blinks.json", "--calib", tmp_path / "result.json",
                   "--height-m", "0.5", "-o", out])
    assert "localize:" in res.output
    pts = io.read_model(out, Points)
    assert pts.height_m == 0.5 and pts.points and pts.calib is not None
    res = run_cli(["localize", tmp_path / "result.json", "--calib", tmp_path / "result.json",
                   "-o", out], expect=3)
    assert "expected a capture file" in res.output


def _renumbered(blinks: Blinks, offset: int) -> Blinks:
    """The same blinks with every camera id shifted by ``offset`` (cameras of another rig)."""
    return blinks.model_copy(update={"blinks": [b.model_copy(update={"camera_id": b.camera_id + offset})
                                                for b in blinks.blinks]})


def test_cameras_missing_from_the_calibration_are_named_in_a_warning(tmp_path: Path) -> None:
    calib = sample_result()
    good = blinks_of(calib, leds(10), 0.1)
    # cameras 0-3 known, and the same blinks again as cameras 12-15 the calibration lacks
    both = good.model_copy(update={"blinks": good.blinks + _renumbered(good, 12).blinks})
    io.write_model(tmp_path / "result.json", calib)
    io.write_model(tmp_path / "blinks.json", both)
    pts = localize.run(str(tmp_path / "blinks.json"), calib)
    assert pts.summary["unknown_camera_ids"] == [12, 13, 14, 15]
    assert pts.summary["dropped"]["camera_not_in_calibration"] == len(good.blinks)
    res = run_cli(["localize", tmp_path / "blinks.json", "--calib", tmp_path / "result.json",
                   "-o", tmp_path / "points.json"])
    warnings = [ln for ln in res.stderr.splitlines() if "WARNING" in ln]
    assert len(warnings) == 1 and "camera id 12, 13, 14, 15" in warnings[0]
    # a capture whose cameras all fit: no warning
    io.write_model(tmp_path / "ok.json", good)
    res = run_cli(["localize", tmp_path / "ok.json", "--calib", tmp_path / "result.json",
                   "-o", tmp_path / "points.json"])
    assert "WARNING" not in res.stderr


def test_no_localised_led_is_a_runtime_failure(tmp_path: Path) -> None:
    calib = sample_result()
    io.write_model(tmp_path / "result.json", calib)
    # every camera of another rig: nothing can be localised
    io.write_model(tmp_path / "blinks.json", _renumbered(blinks_of(calib, leds(10), 0.1), 12))
    out = tmp_path / "points.json"
    res = run_cli(["localize", tmp_path / "blinks.json", "--calib", tmp_path / "result.json",
                   "-o", out], expect=1)
    errors = [ln for ln in res.stderr.splitlines() if "error" in ln]
    assert len(errors) == 1 and "no LED could be localised" in errors[0]
    assert "12, 13, 14, 15" in errors[0] and not out.exists()


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "11"])
def test_height_must_be_a_finite_number_in_range(tmp_path: Path, value: str) -> None:
    calib = sample_result()
    io.write_model(tmp_path / "result.json", calib)
    io.write_model(tmp_path / "blinks.json", blinks_of(calib, leds(5), 0.1))
    res = run_cli(["localize", tmp_path / "blinks.json", "--calib", tmp_path / "result.json",
                   "--height-m", value, "-o", tmp_path / "points.json"], expect=2)
    assert "--height-m" in res.stderr and "internal error" not in res.output
    assert not (tmp_path / "points.json").exists()


def test_is_capture_tells_a_capture_from_other_files(tmp_path: Path) -> None:
    """formats.capture.is_capture: True for a file the capture writer made (also gzipped), False for a
    blinks document, a CAN log line and an empty file; a missing file is InvalidInput naming it."""
    import gzip

    from pixart_cli.errors import InvalidInput
    from pixart_cli.formats.capture import is_capture

    header = CaptureHeader(schema_version="pixart.capture/1", type="header", source={"kind": "test"},
                           base_id=100, tool_version=__version__)
    cap = tmp_path / "cap.json"
    with CaptureWriter(cap, header, fsync=False):  # a header alone: killed at once
        pass
    (tmp_path / "cap.json.gz").write_bytes(gzip.compress(cap.read_bytes()))
    blinks = tmp_path / "blinks.json"
    blinks.write_text('{"schema_version": "pixart.blinks/1", "session": "s", "blinks": []}\n')
    log = tmp_path / "can.log"
    log.write_text("(1700000000.000000) can0 123#0011223344556677\n")
    (tmp_path / "empty.json").write_text("")
    assert is_capture(cap) and is_capture(tmp_path / "cap.json.gz")
    assert not any(is_capture(p) for p in (blinks, log, tmp_path / "empty.json"))
    with pytest.raises(InvalidInput, match="nope.json: no such file"):
        is_capture(tmp_path / "nope.json")
