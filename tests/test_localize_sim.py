"""localize on a simulated capture of the lab rig, against the simulator's truth (truth.json)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from pixart_cli import __version__, io
from pixart_cli.localize import stage as localize
from pixart_cli.models.base import Provenance
from pixart_cli.models.points import Points
from pixart_cli.models.result import Convergence, Result, ResultCamera, Verdict
from pixart_cli.models.rig import Rig
from pixart_cli.models.truth import Truth
from tests.conftest import SAMPLES


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """30 presses on the lab rig (true poses ~5 cm / 2 deg off the nominal rig), no glitches and
    no moving boards, so every LED's true position is the truth's board pose times the LED."""
    from pixart_cli.capture import stage as capture
    from pixart_cli.filter import stage as filter
    from pixart_cli.simulate import stage as simulate

    out = tmp_path_factory.mktemp("localize")
    rig = io.read_model(SAMPLES / "rig.json", Rig)
    truth = simulate.run(rig, out, presses=30, seed=5, glitch_rate=0.0, lost_rate=0.0,
                         moving_fraction=0.0, tilted_fraction=0.5)
    capture.replay(str(out / "capture.log"), rig, str(out / "raw.json"))
    io.write_model(out / "blinks.json", filter.run(str(out / "raw.json"), rig))
    return {"out": out, "rig": rig, "truth": truth}


def calib_of(truth: Truth, shift: dict[str, list[float]] | None = None) -> Result:
    """A Result holding the true cameras (optionally with some positions shifted, m)."""
    cams = []
    for c in truth.cameras:
        T = np.asarray(c.T_ref_cam, dtype=float).copy()
        T[:3, 3] += (shift or {}).get(c.name, [0.0, 0.0, 0.0])
        cams.append(ResultCamera(name=c.name, camera_id=c.camera_id, model=c.model, values=c.values,
                                 sigma=[None] * len(c.values), T_ref_cam=T.tolist(), rms_px=None,
                                 n_observations=0))
    return Result(schema_version="pixart.result/1", reference_frame="simulated truth", rms_px=None,
                  verdict=Verdict(status="accepted"), cameras=cams,
                  convergence=Convergence(success=True, status="truth"),
                  provenance=Provenance(tool_version=__version__))


def true_led(truth: Truth, rig: Rig, t_s: float) -> np.ndarray | None:
    """Where the LED lit at time t_s really was (None between blinks)."""
    blink = rig.board.blink
    starts = np.array([p.t_press_s for p in truth.presses])
    k = int(np.searchsorted(starts, t_s, side="right")) - 1
    if k < 0:
        return None
    dt = t_s - starts[k] - blink.lead_s
    i = int(np.floor(dt / blink.period_s + 0.25))   # blink starts are late by a sample at most
    if not 0 <= i < len(rig.board.points_m):
        return None
    T = np.asarray(truth.presses[k].T_ref_board)
    return T[:3, :3] @ np.asarray(rig.board.points_m[i]) + T[:3, 3]


def _errors(points: Points, truth: Truth, rig: Rig) -> np.ndarray:
    errs = []
    for p in points.points:
        if p.method != "triangulated":
            continue
        x = true_led(truth, rig, p.t_s)
        assert x is not None, f"a localized LED at {p.t_s} matches no blink of the truth"
        errs.append(np.linalg.norm(np.asarray(p.xyz_m) - x))
    return np.asarray(errs)


@pytest.mark.parametrize("source", ["blinks.json", "raw.json"])
def test_true_calibration_puts_leds_within_a_few_mm(sim: dict[str, Any], source: str) -> None:
    pts = localize.run(str(sim["out"] / source), calib_of(sim["truth"]), height_m=0.45)
    errs = _errors(pts, sim["truth"], sim["rig"])
    assert len(errs) >= 20, "too few LEDs seen by two cameras: the test would prove nothing"
    # One sample: 0.4 px noise plus integer pixels (0.29 px) ~0.5 px, ~1 mm across each ray at
    # ~2.2 m and f ~1200 px; an averaged blink ~0.15 px, ~0.3 mm. Depth along a ~30 deg ray pair is
    # 3-4x worse, so p95 ~4 mm per sample and ~1.5 mm per blink; limits leave a margin of ~2.
    median, p95 = (1.5e-3, 3e-3) if source == "blinks.json" else (3e-3, 8e-3)
    assert np.median(errs) < median and np.percentile(errs, 95) < p95
    spread = pts.summary["spread_mm"]
    assert spread["median"] < 1.5 and pts.summary["n_triangulated"] == len(errs)


def test_disagreement_grows_with_a_perturbed_calibration(sim: dict[str, Any]) -> None:
    path = str(sim["out"] / "blinks.json")
    good = localize.run(path, calib_of(sim["truth"]))
    moved = localize.run(path, calib_of(sim["truth"], {"cam01": [0.0, 0.02, 0.0]}))
    nominal = localize.run(path, _nominal(sim["rig"], sim["truth"]))   # the uncalibrated rig
    g, m, n = (x.summary["spread_mm"]["median"] for x in (good, moved, nominal))
    # a 2 cm error of one camera: several mm between its rays and the others' (the median over all
    # LEDs is diluted by those cam01 did not see, hence the per-pair check below)
    assert m > 3 * g
    assert n > 3 * g and n > 5.0       # ~5 cm / 2 deg errors everywhere: cm between rays
    pairs = moved.summary["pairs"]
    assert max(v["median_mm"] for k, v in pairs.items() if "cam01" in k) > 3.0
    assert all(v["median_mm"] < 1.5 for k, v in pairs.items() if "cam01" not in k)


def _nominal(rig: Rig, truth: Truth) -> Result:
    """The rig file's guessed poses with the true intrinsics: what the lab had before calibrating."""
    from pixart_cli import geometry

    res = calib_of(truth)
    for cam, rc in zip(res.cameras, rig.cameras, strict=True):
        assert rc.pose_guess is not None
        cam.T_ref_cam = geometry.parse_transform(rc.pose_guess.value).tolist()
    return res
