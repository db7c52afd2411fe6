"""The issue-12 checker (hidden rigs): a 6-camera rig written by hand from the README (a 3 x 2 grid
at 1 m pitch, names of a hall, base_id as hex), one simulated night of it (``pixart simulate --rig``:
the truth is the hand rig perturbed by +-5 cm / +-2 deg, so the guesses carry realistic errors;
100 presses, 40 % tilted by hand as the simulator does by default), then the whole pipeline as
subprocesses (validate, capture --from-log, filter, merge, job, solve) with each mistake users
make. None may end ``accepted`` with exit 0; the good rig still is, and matches the truth.

Each case asserts the first stage that stops, its exit code and its one-line message. Mistakes in
the pose guesses or the camera model do not change capture, filter or merge (they do not read
them), so those cases run validate, then job and solve on the good night's sets.json; mistakes in
the CAN mapping, the image size or the board run the whole pipeline on the night's capture.log.
One simulated night is shared (module fixture). Fast subset (``-m "not slow"``): the good rig and
every case stopped before the solve, ~15 s; the solved cases are slow (~2.5 min, 88 s of it the
board with its LEDs in the wrong order)."""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pixart_cli import geometry

PIXART = str(Path(sys.executable).parent / "pixart")
PRESSES, SEED = 100, 7

# written as a user would from the README's minimal rig.json: 3 x 2 cameras 1 m apart, 2.6 m up,
# looking down with the lab's four yaws; base_id as the hex string of the camera's manual
HAND_RIG = """{
  "schema_version": "pixart.rig/1",
  "name": "hall, 6 cameras (3 x 2)",
  "can": {"base_id": "0x64", "bitrate": 1000000, "absent_rule": "y1023"},
  "image": {"width": 1024, "height": 768},
  "board": {"points_m": [[0, 0.12, 0], [0, 0, 0], [0.262, 0, 0], [0.262, 0.12, 0]],
            "blink": {"lead_s": 0.2, "on_s": 0.1, "off_s": 0.1},
            "height_m": 0.45},
  "sample_rate_hz": 100,
  "cameras": [
    {"name": "left_front", "camera_id": 0, "model": "eucm", "values": [0.01, 1.0, 1175, 1175, 512, 384],
     "pose_guess": {"value": [0.0, 0.0, 2.6, 0.0, -3.1416, 0.0], "sigma_m": 0.1, "sigma_rad": 0.2}},
    {"name": "mid_front", "camera_id": 1, "model": "eucm", "values": [0.01, 1.0, 1175, 1175, 512, 384],
     "pose_guess": {"value": [1.0, 0.0, 2.6, 3.1416, 0.0, 0.0], "sigma_m": 0.1, "sigma_rad": 0.2}},
    {"name": "right_front", "camera_id": 2, "model": "eucm", "values": [0.01, 1.0, 1175, 1175, 512, 384],
     "pose_guess": {"value": [2.0, 0.0, 2.6, 0.0, -3.1416, 0.0], "sigma_m": 0.1, "sigma_rad": 0.2}},
    {"name": "left_back", "camera_id": 3, "model": "eucm", "values": [0.01, 1.0, 1175, 1175, 512, 384],
     "pose_guess": {"value": [0.0, 1.0, 2.6, 2.2214, 2.2214, 0.0], "sigma_m": 0.1, "sigma_rad": 0.2}},
    {"name": "mid_back", "camera_id": 4, "model": "eucm", "values": [0.01, 1.0, 1175, 1175, 512, 384],
     "pose_guess": {"value": [1.0, 1.0, 2.6, 2.2214, -2.2214, 0.0], "sigma_m": 0.1, "sigma_rad": 0.2}},
    {"name": "right_back", "camera_id": 5, "model": "eucm", "values": [0.01, 1.0, 1175, 1175, 512, 384],
     "pose_guess": {"value": [2.0, 1.0, 2.6, 3.1416, 0.0, 0.0], "sigma_m": 0.1, "sigma_rad": 0.2}}
  ]
}"""


def pixart(*args: Any) -> tuple[int, str]:
    """``pixart ARGS`` as a subprocess: (exit code, stdout + stderr). Never a traceback."""
    p = subprocess.run([PIXART, *map(str, args)], capture_output=True, text=True, timeout=900)
    text = p.stdout + p.stderr
    assert "Traceback" not in text, text
    return p.returncode, text


@pytest.fixture(scope="module")
def night(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The hand rig's night: capture.log, truth.json and the good rig's sets.json."""
    d = tmp_path_factory.mktemp("hidden")
    (d / "hand_rig.json").write_text(HAND_RIG)
    code, text = pixart("simulate", "--rig", d / "hand_rig.json", "--out", d / "sim", "--presses", PRESSES,
                        "--seed", SEED, "-q")
    assert code == 0, text
    rig = json.loads(HAND_RIG)
    good = d / "good"
    stage, code, text = run_pipeline(good, rig, d / "sim" / "capture.log", upto="merge")
    assert (stage, code) == ("merge", 0), text
    return {"dir": d, "rig": rig, "log": d / "sim" / "capture.log", "sets": good / "sets.json",
            "truth": json.loads((d / "sim" / "truth.json").read_text())}


STAGES = ("validate", "capture", "filter", "merge", "job", "solve")


def run_pipeline(d: Path, rig: dict[str, Any], log: Path | None, *, sets: Path | None = None,
                 job_args: tuple[str, ...] = (), solve_args: tuple[str, ...] = (),
                 upto: str = "solve") -> tuple[str, int, str]:
    """The stages in order until one exits non-zero (or ``upto``): (that stage, exit code, output).
    With ``sets`` capture, filter and merge are skipped (their output for this rig is ``sets``)."""
    d.mkdir(parents=True, exist_ok=True)
    rp = d / "rig.json"
    rp.write_text(json.dumps(rig, indent=1))
    args = {"validate": [rp],
            "capture": ["--rig", rp, "--from-log", log, "-o", d / "cap.jsonl"],
            "filter": ["--rig", rp, d / "cap.jsonl", "-o", d / "blinks.json"],
            "merge": ["--rig", rp, d / "blinks.json", "-o", d / "sets.json"],
            "job": ["--rig", rp, sets or d / "sets.json", "-o", d / "job.json", *job_args],
            "solve": [d / "job.json", "-o", d / "result.json", *solve_args]}
    out = ""
    for stage in STAGES:
        if sets is not None and stage in ("capture", "filter", "merge"):
            continue
        code, out = pixart(stage, *args[stage])
        if code != 0 or stage == upto:
            return stage, code, out
    return "solve", 0, out


def error_line(text: str) -> str:
    """The one error line of a failed stage (asserted to be one)."""
    lines = [ln for ln in text.splitlines() if ": error: " in ln]
    assert len(lines) == 1, text
    return lines[0]


def truth_errors(res: dict[str, Any], truth: dict[str, Any]) -> tuple[float, float]:
    """(largest relative position error, m; largest rotation error, deg) of the solved cameras
    against the simulator's truth; positions with the common offset removed (the frame is held
    by the 0.1 m pose priors only)."""
    tc = {c["name"]: c for c in truth["cameras"]}

    def T(v: Any) -> np.ndarray:
        return np.asarray(json.loads(v) if isinstance(v, str) else v, dtype=float)

    est = np.array([T(c["T_ref_cam"])[:3, 3] for c in res["cameras"]])
    tru = np.array([T(tc[c["name"]]["T_ref_cam"])[:3, 3] for c in res["cameras"]])
    d = (est - est.mean(0)) - (tru - tru.mean(0))
    # rotations: the frame's common rotation (the chordal mean of est * true^T) removed
    D = [T(c["T_ref_cam"])[:3, :3] @ T(tc[c["name"]]["T_ref_cam"])[:3, :3].T for c in res["cameras"]]
    u, _, vt = np.linalg.svd(sum(D))
    mean = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    rot = [math.degrees(np.linalg.norm(geometry.matrix_to_rotvec(Di @ mean.T))) for Di in D]
    return float(np.abs(d).max()), float(max(rot))


def sigmas(res: dict[str, Any]) -> tuple[float, float]:
    """The largest relative position sigma (m) and relative rotation sigma (deg) of a result."""
    return (max(max(c["relative_position_sigma_m"]) for c in res["cameras"]),
            math.degrees(max(max(c["relative_rotation_sigma_rad"]) for c in res["cameras"])))


def _pose(rig: dict[str, Any], f: Any, only: set[int] | None = None) -> dict[str, Any]:
    rig = copy.deepcopy(rig)
    for i, c in enumerate(rig["cameras"]):
        if only is None or i in only:
            c["pose_guess"]["value"] = f(c["pose_guess"]["value"])
    return rig


def _inverse(v: list[float]) -> list[list[float]]:
    return geometry.format_transform(geometry.invert(geometry.parse_transform(v)), 6)


def _yaw90(v: list[float]) -> list[list[float]]:
    T = geometry.parse_transform(v)
    T[:3, :3] = T[:3, :3] @ geometry.rotvec_to_matrix([0.0, 0.0, math.pi / 2])
    return geometry.format_transform(T, 6)


# ---------------------------------------------------------------------------------- the good rig

@pytest.mark.parametrize("crossval", [pytest.param(False, id="plain"),
                                      pytest.param(True, id="crossval", marks=pytest.mark.slow)])
def test_good_hand_rig_is_accepted_and_matches_the_truth(night: dict[str, Any], tmp_path: Path,
                                                         crossval: bool) -> None:
    stage, code, text = run_pipeline(tmp_path, night["rig"], None, sets=night["sets"],
                                     solve_args=("--cross-validate",) if crossval else ())
    assert (stage, code) == ("solve", 0), text
    res = json.loads((tmp_path / "result.json").read_text())
    assert res["verdict"]["status"] == "accepted"
    assert "accepted, relative position sigma" in text
    if crossval:   # measured 0.76 (positions), 0.30 (projections): inside the limit of 3
        assert "cross-validation measured/predicted" in text
    dpos, drot = truth_errors(res, night["truth"])
    # REFERENCE.md section 7: tens of mm of position sigma at ~100 presses; measured 9.8-19.1 mm
    sig, sig_deg = sigmas(res)
    assert dpos < 3 * sig + 1e-3, (dpos, sig)   # measured 15 mm (sigma up to 19 mm)
    assert drot < 3 * sig_deg, (drot, sig_deg)  # measured 0.54 deg (sigma up to 0.39 deg)


# ------------------------------------------------------------------ stopped before any solve (fast)

def _validate_case(night: dict[str, Any], tmp: Path, rig: dict[str, Any]) -> str:
    stage, code, text = run_pipeline(tmp, rig, night["log"], sets=night["sets"])
    assert (stage, code) == ("validate", 3), text
    return error_line(text)


def test_inverted_pose_guesses_stop_validate(night: dict[str, Any], tmp_path: Path) -> None:
    """Mistake (1) on this grid: the inverses of cameras at (0, 1) and (1, 0) coincide."""
    line = _validate_case(night, tmp_path, _pose(night["rig"], _inverse))
    assert "same position as" in line and "T_cam_ref" in line


def test_degrees_stop_validate(night: dict[str, Any], tmp_path: Path) -> None:
    """Mistake (2)."""
    rig = _pose(night["rig"], lambda v: v[:3] + [math.degrees(x) for x in v[3:]])
    line = _validate_case(night, tmp_path, rig)
    assert "degrees" in line and "radians" in line and "(and 5 more)" in line


def test_millimetre_positions_stop_validate(night: dict[str, Any], tmp_path: Path) -> None:
    line = _validate_case(night, tmp_path, _pose(night["rig"], lambda v: [1000 * x for x in v[:3]] + v[3:]))
    assert "millimetres" in line


def test_guess_copied_from_the_neighbour_stops_validate(night: dict[str, Any], tmp_path: Path) -> None:
    rig = copy.deepcopy(night["rig"])
    rig["cameras"][4]["pose_guess"]["value"] = list(rig["cameras"][3]["pose_guess"]["value"])
    line = _validate_case(night, tmp_path, rig)
    assert "mid_back" in line and "left_back" in line and "copied" in line and "T_cam_ref" not in line


def test_board_in_millimetres_stops_validate(night: dict[str, Any], tmp_path: Path) -> None:
    rig = copy.deepcopy(night["rig"])
    rig["board"]["points_m"] = [[1000 * x for x in p] for p in rig["board"]["points_m"]]
    line = _validate_case(night, tmp_path, rig)
    assert "board" in line and "millimetres" in line


def test_wrong_camera_model_for_the_values_stops_validate(night: dict[str, Any], tmp_path: Path) -> None:
    """The eucm values [alpha, beta, fu, fv, u0, v0] under model ds (also 6 numbers)."""
    rig = copy.deepcopy(night["rig"])
    for c in rig["cameras"]:
        c["model"] = "ds"
    line = _validate_case(night, tmp_path, rig)
    assert "ds parameter fx = 0.01" in line


def _capture_case(night: dict[str, Any], tmp: Path, rig: dict[str, Any]) -> str:
    stage, code, text = run_pipeline(tmp, rig, night["log"])
    assert (stage, code) == ("capture", 3), text
    assert (tmp / "cap.jsonl").exists()   # kept for inspection
    return error_line(text)


def test_wrong_base_id_stops_capture(night: dict[str, Any], tmp_path: Path) -> None:
    """Mistake (3): base_id 0x100, the bus uses 0x64."""
    rig = copy.deepcopy(night["rig"])
    rig["can"]["base_id"] = "0x100"
    line = _capture_case(night, tmp_path, rig)
    assert "0x64+2*5" in line and '"base_id": "0x64"' in line


def test_one_wrong_camera_id_stops_capture(night: dict[str, Any], tmp_path: Path) -> None:
    """Mistake (4), partial: right_back written as 7 (the bus has 5): the other five map."""
    rig = copy.deepcopy(night["rig"])
    rig["cameras"][5]["camera_id"] = 7
    line = _capture_case(night, tmp_path, rig)
    assert "right_back (camera_id 7)" in line and "fix: set right_back camera_id 5" in line


# ------------------------------------------------------------------- the whole pipeline (slow)

@pytest.mark.slow
@pytest.mark.parametrize(("ids", "fix"), [
    ({i: i + 20 for i in range(6)}, "camera_ids [0, 1, 2, 3, 4, 5]"),              # all wrong
    ({4: 8, 5: 9}, "set mid_back camera_id 4, right_back camera_id 5"),             # two wrong
    ({i: i + 1 for i in range(6)}, "subtract 1 from every camera_id"),              # numbered from 1
], ids=["all", "two", "from_one"])
def test_wrong_camera_ids_stop_capture(night: dict[str, Any], tmp_path: Path, ids: dict[int, int],
                                       fix: str) -> None:
    rig = copy.deepcopy(night["rig"])
    for i, cid in ids.items():
        rig["cameras"][i]["camera_id"] = cid
    assert fix in _capture_case(night, tmp_path, rig)


def test_wrong_image_size_stops_capture(night: dict[str, Any], tmp_path: Path) -> None:
    """128 x 96 written for the 1024 x 768 sensor: nearly every point is off the image."""
    rig = copy.deepcopy(night["rig"])
    rig["image"] = {"width": 128, "height": 96}
    line = _capture_case(night, tmp_path, rig)
    assert "6 of 6 cameras" in line and "128 x 96" in line and "image.width" in line


def _rejected(tmp: Path, text: str, code: int, stage: str) -> dict[str, list[dict[str, Any]]]:
    """A solve that wrote a rejected result and exited 4; its failed gates by name."""
    assert (stage, code) == ("solve", 4), text
    res = json.loads((tmp / "result.json").read_text())
    assert res["verdict"]["status"] == "rejected"
    assert "REJECTED (" in text
    bad: dict[str, list[dict[str, Any]]] = {}
    for g in res["verdict"]["gates"]:
        if not g["passed"]:
            bad.setdefault(g["name"], []).append(g)
    return bad


def _solve_case(night: dict[str, Any], tmp: Path, rig: dict[str, Any],
                **kw: Any) -> dict[str, list[dict[str, Any]]]:
    stage, code, text = run_pipeline(tmp, rig, night["log"], sets=night["sets"], **kw)
    return _rejected(tmp, text, code, stage)


@pytest.mark.slow
def test_swapped_camera_ids_are_rejected_by_solve(night: dict[str, Any], tmp_path: Path) -> None:
    """Mistake (4), swapped: every id maps, so only the geometry can tell (solve)."""
    rig = copy.deepcopy(night["rig"])
    a, b = rig["cameras"][1], rig["cameras"][4]
    a["camera_id"], b["camera_id"] = b["camera_id"], a["camera_id"]
    bad = _solve_case(night, tmp_path, rig)
    assert {g["camera"] for g in bad["max_prior_sigma"]} == {"mid_front", "mid_back"}
    assert all("camera_id swapped" in g["detail"] for g in bad["max_prior_sigma"])


@pytest.mark.slow
def test_inverted_guesses_off_the_origin_are_rejected_by_solve(night: dict[str, Any], tmp_path: Path) -> None:
    """Mistake (1) where no two inverses coincide (the grid 0.5 m off the origin): validate cannot
    tell a down-looking camera's inverse from a guess (same height, same axis); the solve can."""
    rig = _pose(night["rig"], lambda v: [v[0] + 0.5, v[1] + 0.5, *v[2:]])
    rig = _pose(rig, _inverse)
    bad = _solve_case(night, tmp_path, rig)
    assert len(bad["max_prior_sigma"]) >= 5
    assert all("T_cam_ref" in g["detail"] for g in bad["max_prior_sigma"])


@pytest.mark.slow
def test_yaw_off_by_a_quarter_turn_is_rejected_and_named(night: dict[str, Any], tmp_path: Path) -> None:
    """One camera's guess turned 90 deg about its optical axis. The solve finds the camera's true
    rotation (87 deg from the guess) but the guess is 7.6 sigma off it, and its pull moves the
    cameras (54 mm from the truth against 15 mm with the right guess): rejected, naming the quarter
    turn, is right; the guess fixed, the same night is accepted (test_good_hand_rig_...)."""
    bad = _solve_case(night, tmp_path, _pose(night["rig"], _yaw90, {2}))
    [g] = bad["max_prior_sigma"]
    assert g["camera"] == "right_front" and "-90 deg about the optical axis" in g["detail"]
    res = json.loads((tmp_path / "result.json").read_text())
    _, drot = truth_errors(res, night["truth"])
    assert drot < 3 * sigmas(res)[1]   # the quarter turn was found


@pytest.mark.slow
def test_board_leds_in_the_wrong_order_are_rejected(night: dict[str, Any], tmp_path: Path) -> None:
    """points_m with LEDs 1 and 2 exchanged: any 4 points map onto any 4 by a homography, so no
    stage before the solve can tell; the solve's outliers and residuals can."""
    rig = copy.deepcopy(night["rig"])
    p = rig["board"]["points_m"]
    rig["board"]["points_m"] = [p[1], p[0], p[2], p[3]]
    stage, code, text = run_pipeline(tmp_path, rig, night["log"])
    bad = _rejected(tmp_path, text, code, stage)
    assert "max_outlier_fraction" in bad and "max_noise_ratio" in bad


@pytest.mark.slow
def test_floor_on_a_night_with_tilted_presses_is_rejected(night: dict[str, Any], tmp_path: Path) -> None:
    """Mistake (5): job --floor (every press flat at height_m) on a night with 40 % tilted presses."""
    bad = _solve_case(night, tmp_path, night["rig"], job_args=("--floor",))
    [over] = [g for g in bad["max_outlier_fraction"] if g["camera"] is None]
    assert over["value"] > over["threshold"]


@pytest.mark.slow
def test_ucm_with_beta_as_xi_is_not_accepted_wrongly(night: dict[str, Any], tmp_path: Path) -> None:
    """The eucm beta (1.0) copied as ucm's xi for a nearly pinhole lens: a wrong prior value of a
    parameter the solve estimates. Accepted only if the calibration matches the truth."""
    rig = copy.deepcopy(night["rig"])
    for c in rig["cameras"]:
        c["model"], c["values"] = "ucm", [1.0, 1175, 1175, 512, 384]
    stage, code, text = run_pipeline(tmp_path, rig, night["log"], sets=night["sets"])
    assert stage == "solve" and code in (0, 4), text
    if code == 0:
        res = json.loads((tmp_path / "result.json").read_text())
        dpos, drot = truth_errors(res, night["truth"])
        sig, sig_deg = sigmas(res)   # measured: accepted, 15 mm and 0.46 deg off the truth
        assert dpos < 3 * sig + 1e-3 and drot < 3 * sig_deg, (dpos, drot)


@pytest.mark.slow
def test_camera_knocked_midway_is_rejected_by_the_crossvalidation(tmp_path: Path) -> None:
    """Mistake (6): mid_front knocked by 5 mm and 0.2 deg halfway through the hand rig's night
    (50 presses with the simulated truth, then 50 with mid_front moved, ``--exact``); ``solve
    --cross-validate`` must not accept it (the halves, even / odd presses, disagree beyond their
    prediction; the outlier gate may reject it too)."""
    (tmp_path / "hand_rig.json").write_text(HAND_RIG)
    code, text = pixart("simulate", "--rig", tmp_path / "hand_rig.json", "--out", tmp_path / "a",
                        "--presses", PRESSES // 2, "--seed", SEED, "-q")
    assert code == 0, text
    truth = json.loads((tmp_path / "a" / "truth.json").read_text())
    rig = json.loads(HAND_RIG)
    for cam, true in zip(rig["cameras"], truth["cameras"], strict=True):
        T = np.asarray(json.loads(true["T_ref_cam"]) if isinstance(true["T_ref_cam"], str)
                       else true["T_ref_cam"], dtype=float)
        if cam["name"] == "mid_front":
            T[:3, :3] = T[:3, :3] @ geometry.rotvec_to_matrix(np.radians([0.2, 0.0, 0.0]))
            T[:3, 3] += [0.005, 0.0, 0.0]
        cam["values"] = true["values"]
        cam["pose_guess"]["value"] = geometry.format_transform(T, 6)
    (tmp_path / "b_rig.json").write_text(json.dumps(rig))
    code, text = pixart("simulate", "--rig", tmp_path / "b_rig.json", "--exact", "--out", tmp_path / "b",
                        "--presses", PRESSES // 2, "--seed", SEED + 1, "--start-time", truth["t_end_s"] + 5.0,
                        "-q")
    assert code == 0, text
    log = tmp_path / "night.log"
    log.write_bytes((tmp_path / "a" / "capture.log").read_bytes() + (tmp_path / "b" / "capture.log").read_bytes())
    stage, code, text = run_pipeline(tmp_path / "p", json.loads(HAND_RIG), log, solve_args=("--cross-validate",))
    bad = _rejected(tmp_path / "p", text, code, stage)
    # measured: outliers 15 % (mid_front 37 %), residuals/noise 1.51; since issue 13 (EUCM beta
    # held first) both halves converge and disagree 3.19 x their prediction (the same under
    # OPENBLAS_CORETYPE=Prescott and Haswell); before, half B stuck at max_iterations at 2.07 x:
    # either way the cross-validation gate fails, on the ratio or on the stuck half
    assert any(g["camera"] == "mid_front" for g in bad["max_outlier_fraction"])
    [g] = bad["max_crossval_ratio"]
    assert "did not converge" in g["detail"] or g["value"] > g["threshold"], g
    assert "cross-validation measured/predicted" in text


def test_crossval_gate_fails_on_a_half_that_did_not_converge() -> None:
    """Whatever its ratio: a stuck half confirms no sigma (the knocked night above: 2.07 < 3)."""
    from pixart_cli.solve import gates
    from pixart_cli.solve.result import gate_text

    cv = {"position_ratio": 2.07, "projection_ratio": 0.61, "cameras": [], "converged": [True, False]}
    (g,) = gates.crossval_gate(cv, {})
    assert not g.passed and g.value < g.threshold
    assert gate_text(g) == "cross-validation measured/predicted 2.07, half B did not converge"
    (g,) = gates.crossval_gate({**cv, "converged": [True, True]}, {})
    assert g.passed


def test_localisation_map_with_a_camera_that_sees_no_floor() -> None:
    """The solve's localisation table when a solved camera sees no floor cell (its pose turned to
    the ceiling, as the LED-order case solved it): the map is made, that camera has no cell
    (before: ValueError from an empty Jacobian block, ``internal error``, exit 1)."""
    from pixart_cli.solver import locsigma as ls
    from tests.test_locsigma import _cams

    cams = _cams()
    up = cams[1]
    T = up.T.copy()
    T[:3, :3] = T[:3, :3] @ geometry.rotvec_to_matrix([math.pi, 0.0, 0.0])   # looks at the ceiling
    cams[1] = ls.LocCamera(up.name, up.model, up.values, T, up.width, up.height)
    off = ls.offsets(cams)
    n = off[-1] + cams[-1].n
    cal, tot = ls.height_map_pair(cams, 1e-6 * np.eye(n), 0.45, 0.1, 0.2, align=True)
    assert np.isnan(tot.single[1]).all() and np.isnan(cal.single[1]).all()   # sees no cell
    assert np.isfinite(tot.single[0]).any() and np.isfinite(cal.pair).any()
