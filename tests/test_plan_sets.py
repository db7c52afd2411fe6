"""pixart plan --sets: a plan before any solve, from the rig's priors plus the information of the
presses already made (board poses estimated from the pose guesses); its predicted localisation
sigma against the solve's own prediction from the same sets (an independent linearisation: the
solver's covariance at its solution), and the board poses against the simulator's truth (issue 14)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bench import bench_plan as bp
from pixart_cli import io
from pixart_cli.plan import prior, stage

HEIGHTS = [0.15, 0.45, 0.9]


@pytest.fixture(scope="module")
def lab():  # type: ignore[no-untyped-def]
    rig, truth = bp.lab(1)
    rng = np.random.default_rng(5)
    poses = bp.random_floor(rig, truth, 20, rng) + bp.mixed(rig, truth, 8, 1.0, [0.45, 0.9], rng, grid=False,
                                                           floor_heights=[0.45])
    sets = bp.observe(rig, truth, poses, np.random.default_rng(6))
    return rig, truth, poses, sets


@pytest.fixture(scope="module")
def solved(lab):  # type: ignore[no-untyped-def]
    rig, _, poses, sets = lab
    return bp.solve_sets(rig, sets, poses)


def test_board_poses_of_the_presses_made(lab) -> None:  # type: ignore[no-untyped-def]
    rig, _, poses, sets = lab
    st = stage.prepare(rig, None, HEIGHTS)
    cand, seen, noise = prior.sets_presses(rig, st.cams, sets)
    assert noise == pytest.approx(bp.NOISE_PX)
    assert list(cand.mount) == [m for m, _ in poses]
    centre_b = np.asarray(rig.board.points_m).mean(0)
    for (_, T), c, T_est in zip(poses, cand.xyz, cand.T, strict=True):
        # the pose guesses are a few cm / 1-2 deg off the truth: so are the boards placed through them
        assert np.linalg.norm(c - (T[:3, :3] @ centre_b + T[:3, 3])) < 0.1
        assert np.degrees(np.arccos(np.clip((np.trace(T_est[:3, :3].T @ T[:3, :3]) - 1) / 2, -1, 1))) < 5
    assert seen.sum() == len(sets.observations)


def test_plan_before_any_solve_predicts_what_the_solve_predicts(lab, solved) -> None:  # type: ignore[no-untyped-def]
    rig, _, poses, sets = lab
    prior_only = stage.prepare(rig, None, HEIGHTS)
    st = stage.prepare(rig, None, HEIGHTS, sets=sets)
    assert st.start == f"rig priors + {len(poses)} presses of the sets"
    mine = stage.target(st.rows, st.C0)[1]
    assert stage.target(prior_only.rows, prior_only.C0)[0] > 10 * max(mine)
    cams, C, _ = prior.from_calib(solved)
    free = np.diag(C) > 0
    theirs = stage.target(stage.objective_rows(cams, HEIGHTS, free), C[np.ix_(free, free)])[1]
    for a, b in zip(mine, theirs, strict=True):
        assert 1 / 1.5 < a / b < 1.5, (mine, theirs)


def test_sets_cli(tmp_path: Path, pixart, lab, solved) -> None:  # type: ignore[no-untyped-def]
    rig, _, poses, sets = lab
    io.write_model(tmp_path / "rig.json", rig)
    io.write_model(tmp_path / "sets.json", sets)
    pixart(["plan", "--rig", str(tmp_path / "rig.json"), "--sets", str(tmp_path / "sets.json"), "-n", "2",
            "-o", str(tmp_path / "plan.json")])
    got = json.loads((tmp_path / "plan.json").read_text())
    assert got["extra"]["start"].endswith(f"{len(poses)} presses of the sets")
    assert got["extra"]["presses_made"] == len(poses)
    # with the calibration the sets only mark what was made: the prediction is the calibration's
    io.write_model(tmp_path / "result.json", solved)
    base = ["plan", "--rig", str(tmp_path / "rig.json"), "--calib", str(tmp_path / "result.json"), "-n", "1"]
    pixart(base + ["-o", str(tmp_path / "a.json")])
    pixart(base + ["--sets", str(tmp_path / "sets.json"), "-o", str(tmp_path / "b.json")])
    a, b = (json.loads((tmp_path / f).read_text()) for f in ("a.json", "b.json"))
    assert a["predicted"] == b["predicted"] and b["extra"]["presses_made"] == len(poses)
    assert b["extra"]["start"] == "calibration"
    (tmp_path / "bad.json").write_text("{}")
    out = pixart(["plan", "--rig", str(tmp_path / "rig.json"), "--sets", str(tmp_path / "bad.json"),
                  "-o", str(tmp_path / "p2.json")], expect=3)
    assert "bad.json" in out.output and "Traceback" not in out.output
