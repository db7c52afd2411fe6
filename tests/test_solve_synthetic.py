"""pixart job + solve on synthetic lab data drawn straight from the camera models (known truth).

The generator (also used by tests/test_job_*.py) places the lab's 4 ceiling cameras near their pose
guesses, draws board poses at 0.45 m (flat, or tilted by hand), projects the 4 LEDs with the true
EUCM intrinsics and adds Gaussian noise.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pixart_cli import cameras, geometry
from pixart_cli.models.rig import Rig
from pixart_cli.models.sets import Observation, Press, Sets
from tests.conftest import SAMPLES, run_cli

TRUE_INTRINSICS = [0.05, 1.0, 1210.0, 1205.0, 515.0, 380.0]


def lab_rig(**changes: Any) -> Rig:
    data = json.loads((SAMPLES / "rig.json").read_text())
    data.update(changes)
    return Rig.model_validate(data)


def true_poses(rig: Rig, seed: int, move: dict[int, list[float]] | None = None) -> list[np.ndarray]:
    """T_ref_cam per camera: the pose guess moved by ~3 cm and ~1 deg (``move``: absolute xyz)."""
    rng = np.random.default_rng(seed)
    out = []
    for k, c in enumerate(rig.cameras):
        assert c.pose_guess is not None
        T = geometry.parse_transform(c.pose_guess.value)
        d = np.eye(4)
        d[:3, :3] = geometry.rotvec_to_matrix(rng.normal(0, 0.015, 3))
        T = T @ d
        T[:3, 3] += rng.normal(0, 0.03, 3)
        if move and k in move:
            T[:3, 3] = move[k]
        out.append(T)
    return out


def board_pose(rng: np.random.Generator, centre: np.ndarray, tilted: bool) -> np.ndarray:
    T = np.eye(4)
    R = geometry.rot_z(rng.uniform(-np.pi, np.pi))
    if tilted:
        axis = rng.normal(size=2)
        axis = np.r_[axis / np.linalg.norm(axis), 0.0]
        R = geometry.rotvec_to_matrix(axis * np.radians(rng.uniform(20, 40))) @ R
    T[:3, :3] = R
    T[:3, 3] = [centre[0], centre[1], 0.45]
    return T


def make_sets(rig: Rig, poses: list[np.ndarray], *, presses: int = 80, tilted: float = 0.5,
              noise: float = 0.15, seed: int = 0, outliers: float = 0.0,
              area: tuple[float, float, float, float] = (-0.4, 1.4, -0.4, 1.4),
              intrinsics: list[float] | None = None) -> tuple[Sets, list[np.ndarray]]:
    """Sets of ``presses`` board poses; returns the sets and the true T_ref_board per press."""
    rng = np.random.default_rng(seed)
    model = cameras.get("eucm")
    vals = np.asarray(intrinsics or TRUE_INTRINSICS)
    X = np.asarray(rig.board.points_m)
    pr, obs, boards = [], [], []
    for p in range(presses):
        centre = np.array([rng.uniform(area[0], area[1]), rng.uniform(area[2], area[3])])
        Tb = board_pose(rng, centre, rng.random() < tilted)
        boards.append(Tb)
        seen = []
        for k, cam in enumerate(rig.cameras):
            Xc = geometry.transform(geometry.invert(poses[k]) @ Tb, X)
            uv, ok = model.project(vals, Xc)
            ok &= (Xc[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= 1023) & (uv[:, 1] >= 0) & (uv[:, 1] <= 767)
            if ok.sum() < 1:
                continue
            uvn = uv + rng.normal(0, noise, uv.shape)
            bad = rng.random(len(uv)) < outliers
            uvn[bad] = rng.uniform([0, 0], [1023, 767], (int(bad.sum()), 2))
            pts = [[float(a), float(b)] if o else None for (a, b), o in zip(uvn, ok, strict=True)]
            obs.append(Observation(press=p, camera_id=cam.camera_id, camera=cam.name, points=pts,
                                   stderr_px=[noise if o else None for o in ok], complete=bool(ok.all())))
            seen.append(cam.camera_id)
        pr.append(Press(press=p, session="synthetic", t_start_s=1000.0 + 5 * p, cameras=seen))
    return Sets(schema_version="pixart.sets/1", presses=pr, observations=obs), boards


def write_inputs(tmp: Path, rig: Rig, sets: Sets) -> tuple[Path, Path]:
    from pixart_cli import io

    io.write_model(tmp / "rig.json", rig)
    io.write_model(tmp / "sets.json", sets)
    return tmp / "rig.json", tmp / "sets.json"


def solve_cli(tmp: Path, rig: Rig, sets: Sets, *extra: str, expect: int | None = 0) -> dict[str, Any]:
    """job + solve through the CLI; ``expect=None`` accepts 0 or 4 (a degenerate solve may stop at
    its iteration limit and be rejected: the warnings are what such a test checks)."""
    from click.testing import CliRunner

    from pixart_cli.cli import cli

    rp, sp = write_inputs(tmp, rig, sets)
    run_cli(["job", "--rig", rp, sp, "-o", tmp / "job.json"])
    args = ["solve", tmp / "job.json", "-o", tmp / "result.json", *extra]
    if expect is None:
        got = CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)
        assert got.exit_code in (0, 4), got.output
    else:
        run_cli(args, expect=expect)
    out: dict[str, Any] = json.loads((tmp / "result.json").read_text())
    return out


def relative_position_errors(result: dict[str, Any], poses: list[np.ndarray]) -> np.ndarray:
    """Camera position errors (m) after removing the best rigid offset (the frame is only anchored
    by the 0.1 m priors, so compare the rig's shape): (n_cam, 3)."""
    est = np.array([np.asarray(c["T_ref_cam"])[:3, 3] for c in result["cameras"]])
    tru = np.array([T[:3, 3] for T in poses])
    a, b = est - est.mean(0), tru - tru.mean(0)
    U, _, Vt = np.linalg.svd(b.T @ a)
    D = np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    return np.asarray(a @ R.T - b)


def test_lab_recovers_truth(tmp_path: Path) -> None:
    rig = lab_rig()
    poses = true_poses(rig, 1)
    sets, _ = make_sets(rig, poses, presses=120, tilted=0.6, seed=1)
    res = solve_cli(tmp_path, rig, sets)
    assert res["verdict"]["status"] == "accepted"
    # RMS consistent with the noise: the residual variance factor 2 cost / (m - n) of whitened
    # residuals is 1 for honest stderr (chi-square with ~800 dof: +-5 % at 1 sigma, band 3 sigma);
    # the per-point RMS is below sqrt(2)*sigma since each board pose absorbs 6 of its residuals.
    assert 0.85 < res["extra"]["sigma2"] < 1.15
    assert 0.5 * np.sqrt(2) * 0.15 < res["rms_px"] < np.sqrt(2) * 0.15
    for c in res["cameras"]:
        v, s = np.asarray(c["values"]), c["sigma"]
        for j in (2, 3, 4, 5):   # fu fv u0 v0 within 3 sigma of the truth
            assert s[j] is not None and abs(v[j] - TRUE_INTRINSICS[j]) < 3 * s[j] + 1e-9, (c["name"], j)
        # only alpha*beta is determined at this field of view (beta held): compare the product
        comb = {d["camera"]: d for d in res["extra"]["determined_combinations"]}
        if c["name"] in comb and comb[c["name"]]["sigma"]:
            d = comb[c["name"]]
            assert abs(d["value"] - 0.05) < 3 * d["sigma"] + 1e-3
    # projections: true points of a fresh board pose land within 3 sigma-ish of the solved model
    err = relative_position_errors(res, poses)
    sig = np.array([c["position_sigma_m"] for c in res["cameras"]])
    assert np.all(np.abs(err) < 3 * sig + 1e-3)
    assert np.abs(err).max() < 0.05   # a few cm for 120 presses (REFERENCE.md section 7)
    # the rig's shape against the relative sigmas (frame removed, ~3 mm instead of ~60 mm), after
    # the alignment they are defined by: 12 errors all within 4 sigma (p ~ 1e-3 of failing)
    from pixart_cli.solve.relative import rigid_fit
    est = np.array([c["T_ref_cam"] for c in res["cameras"]])
    tru = np.asarray(poses)
    G = rigid_fit(tru[:, :3, 3], tru[:, :3, :3], est[:, :3, 3], est[:, :3, :3],
                  res["relative_pose"]["length_scale_m"])
    rel_err = est[:, :3, 3] - (tru[:, :3, 3] @ G[:3, :3].T + G[:3, 3])
    rel_sig = np.array([c["relative_position_sigma_m"] for c in res["cameras"]])
    assert np.all(rel_sig < 0.2 * sig)
    assert np.all(np.abs(rel_err) < 4 * rel_sig), np.abs(rel_err) / rel_sig


def test_flat_boards_warn(tmp_path: Path) -> None:
    rig = lab_rig()
    poses = true_poses(rig, 2)
    sets, _ = make_sets(rig, poses, presses=40, tilted=0.0, seed=2)
    res = solve_cli(tmp_path, rig, sets, expect=None)
    codes = {w["code"] for w in res["warnings"]}
    assert "focal_height_entangled" in codes
    w = next(w for w in res["warnings"] if w["code"] == "focal_height_entangled")
    assert "height" in w["advice"] and "tilted" in w["advice"]


def test_disconnected_camera_is_an_error(tmp_path: Path) -> None:
    rig = lab_rig()
    poses = true_poses(rig, 3, move={3: [6.0, 6.0, 2.6]})
    s1, _ = make_sets(rig, poses, presses=40, seed=3)
    s2, _ = make_sets(rig, poses, presses=10, seed=4, area=(5.9, 6.1, 5.9, 6.1))
    obs = list(s1.observations) + [o.model_copy(update={"press": o.press + 40}) for o in s2.observations]
    pr = list(s1.presses) + [p.model_copy(update={"press": p.press + 40}) for p in s2.presses]
    sets = Sets(schema_version="pixart.sets/1", presses=pr, observations=obs)
    rp, sp = write_inputs(tmp_path, rig, sets)
    run_cli(["job", "--rig", rp, sp, "-o", tmp_path / "job.json"])
    out = run_cli(["solve", tmp_path / "job.json", "-o", tmp_path / "r.json"], expect=4)
    assert "{cam00, cam01, cam02}" in out.output and "{cam03}" in out.output
    assert len(out.output.strip().splitlines()) == 1


def test_outliers_robust(tmp_path: Path) -> None:
    rig = lab_rig()
    poses = true_poses(rig, 5)
    sets, _ = make_sets(rig, poses, presses=80, tilted=0.6, seed=5, outliers=0.05)
    # the default loss is huber with outlier rejection; 5 % injected outliers: the outlier gate's
    # default (5 %) would reject this night, so it is raised here
    res = solve_cli(tmp_path, rig, sets, "--max-outliers", "0.2")
    n_out = sum(c["n_outliers"] for c in res["cameras"])
    n_all = n_out + res["n_points"]
    # ~5 % replaced by random pixels; with 4 points per view an outlier also spoils the fit of
    # its neighbours, which may then be rejected too: so between 3 % and 20 %
    assert 0.03 * n_all < n_out < 0.2 * n_all
    assert res["rms_px"] < 1.2 * np.sqrt(2) * 0.15  # the inliers fit at the noise level
    for c in res["cameras"]:
        for j in (2, 3, 4, 5):
            assert abs(c["values"][j] - TRUE_INTRINSICS[j]) < 3 * c["sigma"][j] + 1e-9


def test_max_rms_gate_rejects_and_writes(tmp_path: Path) -> None:
    rig = lab_rig()
    poses = true_poses(rig, 6)
    sets, _ = make_sets(rig, poses, presses=40, seed=6)
    res = solve_cli(tmp_path, rig, sets, "--max-rms", "0.05", expect=4)
    assert res["verdict"]["status"] == "rejected"
    assert res["verdict"]["failed"] == ["max_rms_px"]
    assert res["rms_px"] > 0.05 and res["cameras"][0]["values"]


def test_too_few_observations(tmp_path: Path) -> None:
    rig = lab_rig()
    poses = true_poses(rig, 7)
    sets, _ = make_sets(rig, poses, presses=60, seed=7)
    res = solve_cli(tmp_path, rig, sets, "--min-observations", "500", expect=4)
    assert {w["code"] for w in res["warnings"]} >= {"too_few_observations"}
    assert "min_observations" in res["verdict"]["failed"]


@pytest.mark.slow
def test_cross_validate(tmp_path: Path) -> None:
    rig = lab_rig()
    poses = true_poses(rig, 8)
    sets, _ = make_sets(rig, poses, presses=120, tilted=0.6, seed=8)
    res = solve_cli(tmp_path, rig, sets, "--cross-validate")
    cv = res["cross_validation"]
    assert [c["camera"] for c in cv["cameras"]] == ["cam00", "cam01", "cam02", "cam03"]
    for c in cv["cameras"]:
        # two halves of 60 presses: focal sigma ~15 px per half (REFERENCE.md section 7) so the
        # projections disagree by pixels, not hundreds; camera positions by centimetres
        assert c["projection_rms_px"] is not None and c["projection_rms_px"] < 60
        assert c["position_difference_mm"] < 150
        # next to each figure, the disagreement the halves' own sigmas predict, and the ratio
        # (its calibration against the truth: tests/test_relative_sigma.py)
        assert c["position_difference_predicted_mm"] > 0 and c["projection_predicted_rms_px"] > 0
        assert 0.05 < c["position_ratio"] < 5 and 0.05 < c["projection_ratio"] < 5
    assert 0.2 < cv["position_ratio"] < 3 and 0.2 < cv["projection_ratio"] < 3


def intrinsic_z_scores(tmp_path: Path, seeds: Any) -> np.ndarray:
    """(error / reported sigma) of fu, fv, u0, v0 and the determined alpha*beta of every camera,
    one lab night of 100 presses (60 % tilted) per seed, solved by the stage with its defaults."""
    from pixart_cli.job.stage import build
    from pixart_cli.solve.stage import run

    z: list[float] = []
    for seed in seeds:
        rig = lab_rig()
        sets, _ = make_sets(rig, true_poses(rig, seed), presses=100, tilted=0.6, seed=seed)
        job, files = build(rig, sets)
        d = tmp_path / f"s{seed}"
        d.mkdir()
        for name, content in files.items():
            (d / name).write_text(json.dumps(content))
        res = run(job, d)
        for c in res.cameras:
            for j in (2, 3, 4, 5):
                s = c.sigma[j]
                assert s is not None
                z.append((c.values[j] - TRUE_INTRINSICS[j]) / s)
        for comb in res.extra["determined_combinations"]:
            if comb["name"] == "alpha*beta" and comb["sigma"]:
                z.append((comb["value"] - TRUE_INTRINSICS[0] * TRUE_INTRINSICS[1]) / comb["sigma"])
    return np.asarray(z)


@pytest.mark.slow
def test_uncertainty_is_honest(tmp_path: Path) -> None:
    """Pooled over 4 cameras x (fu, fv, u0, v0, alpha*beta) x 6 seeds (120 errors), the RMS of
    error / reported sigma lies in [0.75, 1.33] and >= 95 % of the errors are within 3 sigma
    (the issue's acceptance band; measured 1.08 and 99 % for these seeds)."""
    za = intrinsic_z_scores(tmp_path, range(20, 26))
    assert len(za) >= 96
    assert 0.75 < float(np.sqrt(np.mean(za ** 2))) < 1.33
    assert float(np.mean(np.abs(za) < 3)) >= 0.95


def test_silent_camera_is_reported(tmp_path: Path) -> None:
    """A camera with no observation stays in the result (null sigmas) and the gate rejects it."""
    rig = lab_rig()
    sets, _ = make_sets(rig, true_poses(rig, 9), presses=50, seed=9)
    sets = sets.model_copy(update={"observations": [o for o in sets.observations if o.camera_id != 2]})
    res = solve_cli(tmp_path, rig, sets, expect=4)
    cam = next(c for c in res["cameras"] if c["name"] == "cam02")
    assert cam["n_observations"] == 0 and all(s is None for s in cam["sigma"])
    assert "min_observations" in res["verdict"]["failed"]
    assert any(w["code"] == "too_few_observations" and w["cameras"] == ["cam02"] for w in res["warnings"])
    others = [c for c in res["cameras"] if c["name"] != "cam02"]
    assert all(c["rms_px"] is not None and c["rms_px"] < 0.3 for c in others)


def test_measured_heights_pin_the_rig(tmp_path: Path) -> None:
    """Camera heights measured to 2 mm as per-axis pose priors: every camera's absolute height is
    within 3 sigma (~2 mm) of the truth, and the rig's shape within a few mm."""
    poses = true_poses(lab_rig(), 31)
    d = lab_rig().model_dump()
    for k, c in enumerate(d["cameras"]):
        c["pose_guess"]["value"][2] = float(poses[k][2, 3])
        c["pose_guess"]["sigma_m"] = [0.1, 0.1, 0.002]
    rig = Rig.model_validate(d)
    sets, _ = make_sets(rig, poses, presses=100, tilted=0.4, seed=31)
    res = solve_cli(tmp_path, rig, sets)
    for c, T in zip(res["cameras"], poses, strict=True):
        sz = c["position_sigma_m"][2]
        assert sz < 0.0025
        assert abs(np.asarray(c["T_ref_cam"])[2][3] - T[2, 3]) < 3 * sz
    assert np.abs(relative_position_errors(res, poses)).max() < 0.005


def test_initialisation_picks_the_right_mirror(tmp_path: Path) -> None:
    """All boards tilted 20-40 deg: IPPE's two mirror solutions are nearly equally good per view;
    the consensus over cameras must still start (nearly) every board pose on the right side."""
    from pixart_cli.job.stage import build
    from pixart_cli.solve.init import initialise
    from pixart_cli.solve.jobio import parse

    rig = lab_rig()
    sets, boards = make_sets(rig, true_poses(rig, 13), presses=60, tilted=1.0, noise=0.3, seed=13)
    job, files = build(rig, sets)
    for name, content in files.items():
        (tmp_path / name).write_text(json.dumps(content))
    pj = parse(job, tmp_path)
    _, seq_T = initialise(pj, [c.values.copy() for c in pj.cams])
    init = seq_T["T_ref_board"]
    ang = [np.degrees(np.linalg.norm(geometry.rotation_difference(T[:3, :3], boards[f][:3, :3])))
           for f, T in init.items()]
    # a mirror flip is a rotation of about twice the tilt (40-80 deg); the rig guesses are off by
    # ~1 deg and 3 cm, so a right start is within ~10 deg
    assert len(init) >= 50
    assert np.mean(np.asarray(ang) < 10) >= 0.95, sorted(ang)[-5:]


@pytest.mark.slow
def test_noisy_views_retry_from_the_guesses(tmp_path: Path) -> None:
    """2 px noise on a 26 cm board: the overlap tree from few noisy shared views starts in a wrong
    minimum (measured: variance factor 2.5, camera positions 0.34 m off); the solve notices the
    residuals exceed the stated noise, restarts from the rig's pose guesses and lands right."""
    rig = lab_rig()
    poses = true_poses(rig, 13)
    sets, _ = make_sets(rig, poses, presses=60, tilted=1.0, noise=2.0, seed=13)
    res = solve_cli(tmp_path, rig, sets)
    assert 0.7 < res["extra"]["sigma2"] < 1.3
    assert np.abs(relative_position_errors(res, poses)).max() < 0.1
    assert "residuals_exceed_noise" not in {w["code"] for w in res["warnings"]}


def test_partial_views_in_two_cameras_give_board_poses(tmp_path: Path) -> None:
    """Presses every camera saw with only 3 LEDs: those seen by two or more cameras get a board pose
    (P3P in each camera, chosen and refined over all of them); those seen by one camera do not
    (3 points alone are ambiguous). The poses are checked against the truth in the camera frame
    (the reference frame floats within the 0.1 m priors, the camera-board pose does not)."""
    rig = lab_rig()
    poses = true_poses(rig, 21)
    sets, boards = make_sets(rig, poses, presses=90, tilted=0.6, seed=21)
    by_press: dict[int, list[Observation]] = {}
    for o in sets.observations:
        by_press.setdefault(o.press, []).append(o)
    multi = [p for p, obs in by_press.items() if sum(sum(x is not None for x in o.points) >= 3 for o in obs) >= 2]
    partial = set(multi[::4][:12])    # ~12 presses made partial in every camera
    obs_out = []
    for o in sets.observations:
        if o.press in partial:
            pts = list(o.points)
            seen = [k for k, x in enumerate(pts) if x is not None]
            if len(seen) < 3:
                continue   # keep only 3-LED views of these presses
            for k in seen[3:]:
                pts[k] = None
            o = o.model_copy(update={"points": pts, "complete": False,
                                     "stderr_px": [0.15 if x is not None else None for x in pts]})
        obs_out.append(o)
    sets = sets.model_copy(update={"observations": obs_out})
    res = solve_cli(tmp_path, rig, sets)
    two = {p for p in partial if sum(o.press == p for o in obs_out) >= 2}
    assert len(two) >= 8
    got = {b["press"]: np.asarray(b["T_ref_board"]) for b in res["board_poses"]}
    assert two <= set(got), sorted(two - set(got))
    cams = [np.asarray(c["T_ref_cam"]) for c in res["cameras"]]

    def errors(p: int) -> tuple[float, float]:
        """(position m, rotation deg) error of press p's board pose in the first camera that saw it."""
        name = next(o.camera for o in obs_out if o.press == p)
        k = next(i for i, c in enumerate(rig.cameras) if c.name == name)
        est = geometry.invert(cams[k]) @ got[p]
        tru = geometry.invert(poses[k]) @ boards[p]
        ang = np.degrees(np.linalg.norm(geometry.matrix_to_rotvec(est[:3, :3].T @ tru[:3, :3])))
        return float(np.linalg.norm(est[:3, 3] - tru[:3, 3])), float(ang)

    full = np.array([errors(p) for p in got if p not in partial])
    part = np.array([errors(p) for p in two])
    # the camera-board pose errors follow the camera's focal-depth entanglement (~1 % in depth)
    # for full presses too: a partial press must be as good as the full ones (within 1.5x their
    # 95th percentile + 3 mm / 0.3 deg for its fewer points); a wrong P3P branch is tens of cm off
    lim_t, lim_r = 1.5 * np.percentile(full, 95, axis=0) + [0.003, 0.3]
    assert np.all(part[:, 0] < lim_t), (part[:, 0], lim_t)
    assert np.all(part[:, 1] < lim_r), (part[:, 1], lim_r)


def test_non_converged_solve_is_rejected(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The convergence gate: value 1 (converged) / 0, threshold 1, the solver status and iterations
    as detail; an iteration limit rejects the result (exit 4) and says why."""
    from pixart_cli.solve import handle
    from pixart_cli.solver import SolveOptions

    rig = lab_rig()
    sets, _ = make_sets(rig, true_poses(rig, 6), presses=40, seed=6)
    (tmp_path / "ok").mkdir()
    res = solve_cli(tmp_path / "ok", rig, sets)
    gate = next(g for g in res["verdict"]["gates"] if g["name"] == "convergence")
    assert gate["value"] == 1.0 and gate["threshold"] == 1 and gate["passed"]
    assert f"after {res['convergence']['iterations']} iterations" in gate["detail"]
    monkeypatch.setattr(handle, "default_options", lambda: SolveOptions(null_ratio=1e-12, max_iterations=2))
    (tmp_path / "bad").mkdir()
    rp, sp = write_inputs(tmp_path / "bad", rig, sets)
    run_cli(["job", "--rig", rp, sp, "-o", tmp_path / "bad" / "job.json"])
    out = run_cli(["solve", tmp_path / "bad" / "job.json", "-o", tmp_path / "bad" / "r.json"], expect=4)
    assert "did not converge" in out.output and "convergence" in out.output
    bad = json.loads((tmp_path / "bad" / "r.json").read_text())
    assert bad["verdict"]["status"] == "rejected" and "convergence" in bad["verdict"]["failed"]
    gate = next(g for g in bad["verdict"]["gates"] if g["name"] == "convergence")
    assert gate["value"] == 0.0 and not gate["passed"] and "max_iterations after" in gate["detail"]
    assert not bad["convergence"]["success"]


def test_min_observations_must_be_non_negative(tmp_path: Path) -> None:
    rig = lab_rig()
    sets, _ = make_sets(rig, true_poses(rig, 23), presses=20, seed=23)
    rp, sp = write_inputs(tmp_path, rig, sets)
    run_cli(["job", "--rig", rp, sp, "-o", tmp_path / "job.json"])
    out = run_cli(["solve", tmp_path / "job.json", "-o", tmp_path / "r.json", "--min-observations", "-1"],
                  expect=2)
    assert "--min-observations" in out.output and not (tmp_path / "r.json").exists()
    # 0 is a valid gate (every camera passes), not replaced by the default 3
    from pixart_cli.solve.stage import run
    job = json.loads((tmp_path / "job.json").read_text())
    r = run(job, tmp_path, min_observations=0)
    assert {g.threshold for g in r.verdict.gates if g.name == "min_observations"} == {0}


def cam03_partial(shared_only: bool, presses: int = 100) -> tuple[Rig, list[np.ndarray], Sets]:
    """The sample rig without pose guesses (the first camera is the frame), its true poses and
    presses where cam03 sees at most 3 LEDs: of every press (``shared_only=False``) or of every
    press another camera saw with 4 (True)."""
    data = json.loads((SAMPLES / "rig.json").read_text())
    poses = true_poses(Rig.model_validate(data), 24)
    for c in data["cameras"]:
        c["pose_guess"] = None
    rig = Rig.model_validate(data)
    sets, _ = make_sets(rig, poses, presses=presses, tilted=0.6, seed=24)
    full = {o.press for o in sets.observations
            if o.camera != "cam03" and sum(x is not None for x in o.points) >= 4}
    obs = []
    for o in sets.observations:
        if o.camera == "cam03" and (not shared_only or o.press in full):
            pts = list(o.points)
            seen = [k for k, x in enumerate(pts) if x is not None]
            for k in seen[3:]:
                pts[k] = None
            o = o.model_copy(update={"points": pts, "complete": False,
                                     "stderr_px": [0.15 if x is not None else None for x in pts]})
        obs.append(o)
    return rig, poses, sets.model_copy(update={"observations": obs})


@pytest.mark.parametrize("shared_only", [False, True])
def test_camera_linked_by_partial_views_is_placed(tmp_path: Path, shared_only: bool) -> None:
    """No pose guesses (the first camera is the frame) and cam03 sees with at most 3 LEDs every
    press (``shared_only=False``: no view for the spanning tree) or every press another camera saw
    with 4 (True: its full views share no press, the overlap graph has it apart, which used to be
    the "components" error): it is placed from the board points of the presses the others
    initialised (resection) and its pose relative to cam00 comes out right. Bound: 5 cm and 3 deg
    of the truth, when a camera left at identity is ~1.4 m off."""
    rig, poses, sets = cam03_partial(shared_only)
    res = solve_cli(tmp_path, rig, sets, expect=None)
    T = {c["name"]: np.asarray(c["T_ref_cam"]) for c in res["cameras"]}
    tru = geometry.invert(poses[0]) @ poses[3]
    assert res["cameras"][3]["n_observations"] > 10
    # the initial value itself (the solver may recover from a bad start; the initialisation must
    # not rely on it): before, cam03 started at the identity (at cam00, 1.4 m off)
    from pixart_cli.solve.init import starts
    from pixart_cli.solve.jobio import parse
    pj = parse(json.loads((tmp_path / "job.json").read_text()), tmp_path, "job")
    _, init_T, _ = starts(pj, [c.values.copy() for c in pj.cams])[0]
    for est in (geometry.invert(T["cam00"]) @ T["cam03"], init_T["T_ref_cam03"]):
        assert np.linalg.norm(est[:3, 3] - tru[:3, 3]) < 0.05
        ang = np.degrees(np.linalg.norm(geometry.matrix_to_rotvec(est[:3, :3].T @ tru[:3, :3])))
        assert ang < 3.0


def test_frame_left_bare_by_rejection_converges(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Lab seed 22, 40 presses: press 38 (4 LEDs in cam02, 1 in cam01) starts on the wrong mirror
    pose (~20 deg off); the Cauchy round settles it where two of cam02's points are flagged, which
    left the frame 3 points for its 6 DoF (no redundancy, no information on the cameras but a
    barely determined, strongly nonlinear pose): LM crept at damping ~1 and hit the 400-iteration
    limit (rejected). The solver now rejects every point of such a frame: converged, accepted,
    and the truth within 3 sigma (intrinsics, camera positions). Since solve/mirrors.py the solve
    turns such a press over to its other mirror after the first solve and re-solves (no outlier
    left); the bare-frame path is checked with that step off."""
    from pixart_cli.solve import mirrors

    rig = lab_rig()
    poses = true_poses(rig, 22)
    sets, _ = make_sets(rig, poses, presses=40, seed=22)
    (tmp_path / "turned").mkdir()
    turned = solve_cli(tmp_path / "turned", rig, sets)
    assert turned["verdict"]["status"] == "accepted" and sum(c["n_outliers"] for c in turned["cameras"]) == 0
    monkeypatch.setattr(mirrors, "better_mirrors", lambda *a: {})
    res = solve_cli(tmp_path, rig, sets)
    assert res["convergence"]["success"] and res["verdict"]["status"] == "accepted"
    assert res["convergence"]["iterations"] < 400
    n_out = {c["name"]: c["n_outliers"] for c in res["cameras"]}
    assert n_out["cam02"] >= 4 and n_out["cam01"] >= 1, n_out   # the whole of press 38
    for c in res["cameras"]:
        v, s = np.asarray(c["values"]), c["sigma"]
        for j in (2, 3, 4, 5):   # fu fv u0 v0 within 3 sigma of the truth (12 values: p ~ 3 %)
            assert s[j] is not None and abs(v[j] - TRUE_INTRINSICS[j]) < 3 * s[j] + 1e-9, (c["name"], j)
    err = relative_position_errors(res, poses)
    sig = np.array([c["position_sigma_m"] for c in res["cameras"]])
    assert np.all(np.abs(err) < 3 * sig + 1e-3)
