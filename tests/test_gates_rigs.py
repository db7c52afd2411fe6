"""Hidden-rig style checks of the gates (issue 12): the simulated 4-camera lab night run through the
whole pipeline with each mistake users make when writing rig.json by hand. None may end accepted
with exit 0; the good rig still is."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pixart_cli import geometry
from pixart_cli.models.result import Result
from pixart_cli.solve import gates
from tests.conftest import run_cli

PRESSES, SEED = 80, 3


@pytest.fixture(scope="module")
def night(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One simulated night through capture, filter and merge with the nominal rig (pose guesses and
    the mapping of bus ids to names do not change those stages' output, so every mistake in the
    pose guesses or camera_ids is the same sets.json read by job with the wrong rig)."""
    d = tmp_path_factory.mktemp("night")
    run_cli(["simulate", "--preset", "ceiling4", "--out", d / "sim", "--presses", PRESSES, "--seed", SEED])
    rig = json.loads((d / "sim" / "rig.json").read_text())
    rp = d / "sim" / "rig.json"
    run_cli(["capture", "--rig", rp, "--from-log", d / "sim" / "capture.log", "-o", d / "cap.jsonl"])
    run_cli(["filter", "--rig", rp, d / "cap.jsonl", "-o", d / "blinks.json"])
    run_cli(["merge", "--rig", rp, d / "blinks.json", "-o", d / "sets.json"])
    return {"dir": d, "rig": rig, "log": d / "sim" / "capture.log", "sets": d / "sets.json"}


def _pipeline(night: dict[str, Any], tmp: Path, rig: dict[str, Any], *job_args: str,
              solve_args: tuple[str, ...] = (), expect_solve: int | None = None) -> tuple[int, dict, str]:
    """job -> solve of the night's sets with ``rig``; (solve exit code, result, output)."""
    rp = tmp / "rig.json"
    rp.write_text(json.dumps(rig))
    run_cli(["job", "--rig", rp, night["sets"], "-o", tmp / "job.json", *job_args])
    return _solve(tmp, *solve_args, expect=expect_solve)


def _solve(tmp: Path, *args: str, expect: int | None = None) -> tuple[int, dict, str]:
    from click.testing import CliRunner

    from pixart_cli.cli import cli

    out = CliRunner().invoke(cli, ["solve", str(tmp / "job.json"), "-o", str(tmp / "result.json"), *args],
                             catch_exceptions=False)
    assert out.exit_code in (0, 4), out.output
    if expect is not None:
        assert out.exit_code == expect, out.output
    res = json.loads((tmp / "result.json").read_text())
    Result.model_validate(res)
    return out.exit_code, res, out.output


def _failed(res: dict) -> dict[str, list[dict]]:
    bad: dict[str, list[dict]] = {}
    for g in res["verdict"]["gates"]:
        if not g["passed"]:
            bad.setdefault(g["name"], []).append(g)
    return bad


def _rejected(code: int, res: dict, text: str) -> dict[str, list[dict]]:
    assert code == 4 and res["verdict"]["status"] == "rejected"
    assert "REJECTED (" in text   # the summary line says why
    return _failed(res)


def test_good_rig_is_accepted_and_says_its_sigmas(night: dict[str, Any], tmp_path: Path) -> None:
    code, res, text = _pipeline(night, tmp_path, night["rig"], solve_args=("--cross-validate",))
    assert code == 0 and res["verdict"]["status"] == "accepted", res["verdict"]["reason"]
    names = {g["name"] for g in res["verdict"]["gates"]}
    assert set(gates.NAMES) - {"max_prior_rotation_rad"} <= names   # every new gate was checked
    for g in res["verdict"]["gates"]:
        assert g["threshold"] is not None and (g["value"] is not None or g["name"] == "max_crossval_ratio")
    summary = [ln for ln in text.splitlines() if ln.startswith("solve: ")][0]
    assert "accepted, relative position sigma" in summary and "cross-validation measured/predicted" in summary
    # the figures shown are the result's own
    rel = [max(c["relative_position_sigma_m"]) for c in res["cameras"]]
    assert f"{1000 * min(rel):.1f}-{1000 * max(rel):.1f} mm" in summary
    # a night with the stated noise: well inside the gates (margins the defaults rest on)
    by = {(g["name"], g.get("camera")): g["value"] for g in res["verdict"]["gates"]}
    assert by[("max_noise_ratio", None)] < 1.2
    assert max(v for (n, _), v in by.items() if n == "max_prior_sigma") < 2.0
    assert by[("max_outlier_fraction", None)] < 0.02


def test_inverted_pose_guesses_are_rejected(night: dict[str, Any], tmp_path: Path) -> None:
    rig = copy.deepcopy(night["rig"])
    for c in rig["cameras"]:   # T_cam_ref written instead of T_ref_cam
        T = geometry.parse_transform(c["pose_guess"]["value"])
        c["pose_guess"]["value"] = geometry.format_transform(geometry.invert(T), 6)
    bad = _rejected(*_pipeline(night, tmp_path, rig))
    assert "max_prior_sigma" in bad
    assert any("T_cam_ref" in (g["detail"] or "") for g in bad["max_prior_sigma"])


def test_swapped_camera_ids_name_the_cameras(night: dict[str, Any], tmp_path: Path) -> None:
    rig = copy.deepcopy(night["rig"])
    a, b = rig["cameras"][0], rig["cameras"][1]
    a["camera_id"], b["camera_id"] = b["camera_id"], a["camera_id"]
    bad = _rejected(*_pipeline(night, tmp_path, rig))
    cams = {g["camera"] for g in bad["max_prior_sigma"]}
    assert cams == {a["name"], b["name"]}
    assert all("camera_id swapped" in g["detail"] for g in bad["max_prior_sigma"])


def test_degrees_refused_by_job_and_rejected_by_solve(night: dict[str, Any], tmp_path: Path) -> None:
    rig = copy.deepcopy(night["rig"])
    for c in rig["cameras"]:
        v = c["pose_guess"]["value"]
        c["pose_guess"]["value"] = v[:3] + [float(np.degrees(x)) for x in v[3:]]
    rp = tmp_path / "rig.json"
    rp.write_text(json.dumps(rig))
    out = run_cli(["validate", rp], expect=3)
    assert "degrees" in out.output and len(out.output.strip().splitlines()) == 1
    # a job written by hand (or by an older pixart) with the same guesses: the solve rejects it
    good = tmp_path / "good"
    good.mkdir()
    _pipeline(night, good, night["rig"])
    job = json.loads((good / "job.json").read_text())
    deg = {c["name"]: c["pose_guess"]["value"] for c in rig["cameras"]}
    for t in job["transformations"]:
        name = t["name"].removeprefix("T_ref_")
        if name in deg:
            t["value"] = deg[name]
    (good / "job.json").write_text(json.dumps(job))
    bad = _rejected(*_solve(good))
    assert len(bad["max_prior_rotation_rad"]) == len(rig["cameras"])


def test_wrong_base_id_stops_capture(night: dict[str, Any], tmp_path: Path) -> None:
    rig = copy.deepcopy(night["rig"])
    rig["can"]["base_id"] = 0x100   # the bus uses 0x64
    rp = tmp_path / "rig.json"
    rp.write_text(json.dumps(rig))
    out = run_cli(["capture", "--rig", rp, "--from-log", night["log"], "-o", tmp_path / "cap.jsonl"], expect=3)
    err = [ln for ln in out.output.splitlines() if "error" in ln]
    assert len(err) == 1
    assert "0x64+2*0" in err[0] and '"base_id": "0x64"' in err[0]   # the ids seen and the fix


@pytest.mark.slow
def test_floor_with_tilted_presses_is_rejected(night: dict[str, Any], tmp_path: Path) -> None:
    bad = _rejected(*_pipeline(night, tmp_path, night["rig"], "--floor"))
    over = [g for g in bad["max_outlier_fraction"] if g["camera"] is None]
    assert over and over[0]["value"] > 0.05


def test_crossval_gate_uses_measured_over_predicted() -> None:
    """The gate on the figures of compare_halves: the larger pooled ratio against the limit."""
    cv = {"position_ratio": 4.2, "projection_ratio": 1.1,
          "cameras": [{"camera": "cam01", "position_difference_mm": 42.0}]}
    (g,) = gates.crossval_gate(cv, {})
    assert not g.passed and g.value == 4.2 and g.threshold == gates.DEFAULTS["max_crossval_ratio"]
    assert "cam01" in (g.detail or "")
    (g,) = gates.crossval_gate({"position_ratio": 1.3, "projection_ratio": 0.4, "cameras": []}, {})
    assert g.passed
    assert gates.crossval_gate(cv, {"max_crossval_ratio": None}) == []
    (g,) = gates.crossval_gate({**cv, "converged": [True, False]}, {})   # say which half failed
    assert not g.passed and "half B did not converge" in (g.detail or "")


def _knocked_night(d: Path, shift_m: float, tilt_deg: float) -> Path:
    """A night whose camera cam01 is knocked midway: 40 presses simulated with the ceiling4 truth,
    then 40 more (``--exact``: the truth of the first part as the rig) with cam01 moved by
    ``shift_m`` along x and turned by ``tilt_deg`` about its x axis, the two capture logs one after
    the other. Returns the folder with rig.json (the nominal rig) and sets.json."""
    run_cli(["simulate", "--preset", "ceiling4", "--out", d / "a", "--presses", 40, "--seed", SEED])
    truth = json.loads((d / "a" / "truth.json").read_text())
    rig = json.loads((d / "a" / "rig.json").read_text())
    for cam, true in zip(rig["cameras"], truth["cameras"], strict=True):
        T = np.asarray(json.loads(true["T_ref_cam"]) if isinstance(true["T_ref_cam"], str)
                       else true["T_ref_cam"], dtype=float)
        if cam["name"] == "cam01":
            T[:3, :3] = T[:3, :3] @ geometry.rotvec_to_matrix(np.radians([tilt_deg, 0.0, 0.0]))
            T[:3, 3] += [shift_m, 0.0, 0.0]
        cam["values"] = true["values"]
        cam["pose_guess"]["value"] = geometry.format_transform(T, 6)
    (d / "b_rig.json").write_text(json.dumps(rig))
    run_cli(["simulate", "--rig", d / "b_rig.json", "--exact", "--out", d / "b", "--presses", 40,
             "--seed", SEED + 1, "--start-time", truth["t_end_s"] + 5.0])
    log = d / "night.log"
    log.write_bytes((d / "a" / "capture.log").read_bytes() + (d / "b" / "capture.log").read_bytes())
    rp = d / "a" / "rig.json"
    run_cli(["capture", "--rig", rp, "--from-log", log, "-o", d / "cap.jsonl"])
    run_cli(["filter", "--rig", rp, d / "cap.jsonl", "-o", d / "blinks.json"])
    run_cli(["merge", "--rig", rp, d / "blinks.json", "-o", d / "sets.json"])
    run_cli(["job", "--rig", rp, d / "sets.json", "-o", d / "job.json"])
    return d


@pytest.mark.slow
@pytest.mark.parametrize("knock", [False, True], ids=["steady", "knocked"])
def test_camera_knocked_midway_fails_the_crossvalidation_gate(tmp_path: Path, knock: bool) -> None:
    """issue 12 item 1 (cross-validation gate, ``solve --cross-validate``): a camera knocked by
    5 mm and 0.2 deg halfway through the night. Measured: the halves disagree 6.6 x what their own
    sigmas predict (limit 3; 4.9 x for a 2 mm / 0.1 deg knock); the same two-part night without
    the knock passes. The summary line and result.json's verdict carry the ratio and the limit.
    How: the halves are even / odd presses, so each holds presses from before and after the
    knock; neither fits cam01's two poses and one half ends at max_iterations hundreds of mm
    from the other (cross_validation.converged [true, false]), which the gate reports as
    disagreement far beyond the prediction. (The outlier gate rejects the night too: cam01 45 %.)
    Time: 15 s steady; the knocked solve runs to its iteration limits, 1-5 min on 2 shared cores."""
    d = _knocked_night(tmp_path, 0.005 if knock else 0.0, 0.2 if knock else 0.0)
    code, res, text = _solve(d, "--cross-validate")
    [g] = [g for g in res["verdict"]["gates"] if g["name"] == "max_crossval_ratio"]
    assert g["threshold"] == gates.DEFAULTS["max_crossval_ratio"] and g["value"] is not None
    assert g["value"] == pytest.approx(max(r for r in (res["cross_validation"]["position_ratio"],
                                                       res["cross_validation"]["projection_ratio"])
                                           if r is not None))
    summary = [ln for ln in text.splitlines() if ln.startswith("solve: ")][0]
    if not knock:
        assert code == 0 and res["verdict"]["status"] == "accepted", res["verdict"]["reason"]
        assert g["passed"] and g["value"] < g["threshold"]
        assert "cross-validation measured/predicted positions" in summary and f"{g['value']:.2f}" in summary
        return
    bad = _rejected(code, res, text)
    assert "max_crossval_ratio" in bad and g["value"] > g["threshold"]
    assert any(b["camera"] == "cam01" for b in bad.get("max_outlier_fraction", []))
    assert f"cross-validation measured/predicted {g['value']:.3g} > {g['threshold']:g}" in summary
