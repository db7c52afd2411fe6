"""pixart plan: contract, greedy bookkeeping (the Woodbury-updated covariance equals the inverse of
the summed information), CLI outputs (issue 14)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pixart_cli import io
from pixart_cli.models.plan import Plan
from pixart_cli.models.rig import Rig
from pixart_cli.plan import info, stage
from tests.conftest import plan_rig


@pytest.fixture(scope="module")
def rig() -> Rig:
    r: Rig = plan_rig()
    return r


def test_plan_from_rig_priors(rig: Rig) -> None:
    plan, st = stage.run(rig, None, heights_m=[0.15, 0.9], n=4)
    assert plan.schema_version == "pixart.plan/1" and len(plan.presses) == 4
    afters = [p.after_mm for p in plan.presses]
    assert plan.predicted.before_mm > afters[0] and all(a >= b - 1e-9 for a, b in zip(afters, afters[1:], strict=False))
    assert plan.predicted.after_mm == pytest.approx(afters[-1], rel=1e-3)
    for p in plan.presses:
        assert p.mount in ("floor", "free") and p.cameras
        if p.mount == "floor":
            assert p.tilt_rad == [0.0, 0.0] and p.height_m in (0.45, 0.9)
    # independent bookkeeping: inverse of prior information + the chosen presses' information
    board = np.asarray(rig.board.points_m)
    fac = info.factors(st.cams, board, st.cand, st.noise_px, st.free)
    nf = int(st.free.sum())
    chosen = [int(np.flatnonzero((np.abs(st.cand.xyz - [p.x_m, p.y_m, p.height_m]) < 1e-3).all(1)
                                 & (np.abs(st.cand.yaw - p.yaw_rad) < 1e-3)
                                 & (np.abs(st.cand.tilt - p.tilt_rad) < 1e-3).all(1))[0]) for p in plan.presses]
    Info = np.linalg.inv(st.C0) + sum(fac.dense(m, nf).T @ fac.dense(m, nf) for m in chosen)
    C = np.linalg.inv(Info)
    assert stage.target(st.rows, C)[0] == pytest.approx(plan.predicted.after_mm, rel=1e-3)


@pytest.mark.slow
def test_floor_press_factor_ignores_the_unknown_board_pose(rig: Rig) -> None:
    """A flat press at a known height: moving the board in x, y, yaw is absorbed (U orthogonal to
    its own pose's pixel motion), and it carries information only on cameras that see it."""
    plan, st = stage.run(rig, None, n=1)
    board = np.asarray(rig.board.points_m)
    fac = info.factors(st.cams, board, st.cand, st.noise_px, st.free)
    seen = fac.seen
    m = int(np.flatnonzero(seen.any(1) & (st.cand.mount == "floor"))[0])
    U = {m: fac.dense(m, int(st.free.sum()))}
    off = np.r_[0, np.cumsum([c.n for c in st.cams])]
    for i in np.flatnonzero(~seen[m]):
        cols = st.free[off[i]:off[i + 1]].sum()
        start = st.free[:off[i]].sum()
        assert np.all(U[m][:, start:start + cols] == 0)
    assert np.linalg.matrix_rank(U[m].T @ U[m]) <= 8 * seen[m].sum() - 3


def test_plan_cli(tmp_path: Path, pixart, rig: Rig) -> None:  # type: ignore[no-untyped-def]
    rp = tmp_path / "rig.json"
    io.write_model(rp, rig)
    out = pixart(["plan", "--rig", str(rp), "--heights-m", "0.45", "-n", "2", "-o", str(tmp_path / "plan.json")])
    plan = io.read_model(tmp_path / "plan.json", Plan)
    assert len(plan.presses) == 2 and (tmp_path / "plan.png").stat().st_size > 1000
    assert "plan: 2 presses" in out.output
    assert json.loads((tmp_path / "plan.json").read_text())["target"]["kind"] == "localisation_p95_mm"
    pixart(["plan", "--rig", str(rp), "--heights-m", "0,x", "-o", str(tmp_path / "p.json")], expect=2)


def test_simulate_follows_the_plan(tmp_path: Path, pixart, rig: Rig) -> None:  # type: ignore[no-untyped-def]
    from pixart_cli.models.plan import PlanPredicted, PlanPress, PlanTarget
    from pixart_cli.models.truth import Truth

    presses = [PlanPress(index=0, mount="floor", x_m=0.2, y_m=0.7, yaw_rad=1.57, height_m=0.9, tilt_rad=[0, 0],
                         gain=0.1),
               PlanPress(index=1, mount="free", x_m=0.5, y_m=0.4, yaw_rad=0.3, height_m=0.6,
                         tilt_rad=[0.4, -0.2], gain=0.1)]
    plan = Plan(schema_version="pixart.plan/1", target=PlanTarget(kind="localisation_p95_mm", heights_m=[0.45]),
                predicted=PlanPredicted(before_mm=1.0, after_mm=0.5), presses=presses)
    io.write_model(tmp_path / "plan.json", plan)
    rp = tmp_path / "rig.json"
    io.write_model(rp, rig)
    pixart(["simulate", "--rig", str(rp), "--out", str(tmp_path / "sim"), "--plan", str(tmp_path / "plan.json")])
    truth = io.read_model(tmp_path / "sim" / "truth.json", Truth)
    assert len(truth.presses) == 2 and [p.tilted for p in truth.presses] == [False, True]
    centre = np.asarray(rig.board.points_m).mean(0)
    for tp, pp in zip(truth.presses, presses, strict=True):
        T = np.asarray(tp.T_ref_board)
        assert T[:3, :3] @ centre + T[:3, 3] == pytest.approx([pp.x_m, pp.y_m, pp.height_m], abs=1e-9)
        R = T[:3, :3]
        assert np.degrees(np.arccos(R[2, 2])) == pytest.approx(np.degrees(np.hypot(0.4, 0.2)), abs=1.0) or pp.mount == "floor"
    pixart(["simulate", "--rig", str(rp), "--out", str(tmp_path / "sim2"), "--plan", str(tmp_path / "plan.json"),
            "--plan-mount", "free"])
    assert len(io.read_model(tmp_path / "sim2" / "truth.json", Truth).presses) == 1
