"""pixart plan --target: the registry's figures recomputed independently from the covariance
(the inverse of the prior information plus the chosen presses' information), the named target is
what the greedy reduces, bad names are one-line errors (issue 14)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pixart_cli import cameras as registry
from pixart_cli import io
from pixart_cli.models.rig import Rig
from pixart_cli.plan import info, stage, targets
from tests.conftest import plan_rig


@pytest.fixture(scope="module")
def rig() -> Rig:
    r: Rig = plan_rig()
    return r


_FACTORS: dict[str, info.Factors] = {}


def _covariance_after(rig: Rig, st: stage.PlanState, plan) -> np.ndarray:  # type: ignore[no-untyped-def]
    board = np.asarray(rig.board.points_m)
    if "f" not in _FACTORS:   # every plan of this rig starts from the same priors and candidates
        _FACTORS["f"] = info.factors(st.cams, board, st.cand, st.noise_px, st.free)
    fac = _FACTORS["f"]
    nf = int(st.free.sum())
    Info = np.linalg.inv(st.C0)
    for p in plan.presses:
        m = int(np.flatnonzero((np.abs(st.cand.xyz - [p.x_m, p.y_m, p.height_m]) < 1e-3).all(1)
                               & (np.abs(st.cand.yaw - p.yaw_rad) < 1e-3)
                               & (np.abs(st.cand.tilt - p.tilt_rad) < 1e-3).all(1))[0])
        U = fac.dense(m, nf)
        Info += U.T @ U
    return np.linalg.inv(Info)


def _layout(st: stage.PlanState, cam: int, names: tuple[str, ...]) -> list[int]:
    """Free-layout indices of the named parameters ('tz' for the height) of camera ``cam``."""
    params = list(registry.info(st.cams[cam].model).params) + ["tx", "ty", "tz", "rx", "ry", "rz"]
    start = sum(c.n for c in st.cams[:cam])
    fidx = np.cumsum(st.free) - 1
    return [int(fidx[start + k]) for k, p in enumerate(params) if p in names and st.free[start + k]]


def test_focal_target(rig: Rig) -> None:
    name = rig.cameras[1].name
    plan, st = stage.run(rig, None, n=3, target_spec=f"focal_sigma:{name}")
    assert plan.target.kind == "focal_sigma" and plan.target.camera == name and plan.target.units == "px"
    C = _covariance_after(rig, st, plan)
    idx = _layout(st, 1, ("fu", "fv", "fx", "fy"))
    assert len(idx) == 2
    assert plan.predicted.target_after == pytest.approx(float(np.sqrt(np.mean(np.diag(C)[idx]))), rel=1e-3)
    assert plan.predicted.target_before == pytest.approx(float(np.sqrt(np.mean(np.diag(st.C0)[idx]))), rel=1e-3)
    assert plan.predicted.target_after < 0.5 * plan.predicted.target_before
    # the plan aimed at this camera's focal length gets it lower than the localisation plan does
    dflt, st2 = stage.run(rig, None, n=3)
    C2 = _covariance_after(rig, st2, dflt)
    assert plan.predicted.target_after <= float(np.sqrt(np.mean(np.diag(C2)[idx]))) * (1 + 1e-6)
    assert name in plan.presses[0].cameras


def test_worst_camera_height_target(rig: Rig) -> None:
    plan, st = stage.run(rig, None, n=3, target_spec="worst_camera_height")
    assert plan.target.kind == "worst_camera_height" and plan.target.units == "mm"
    C = _covariance_after(rig, st, plan)
    idx = [j for i in range(len(st.cams)) for j in _layout(st, i, ("tz",))]
    assert len(idx) == len(st.cams)
    assert plan.predicted.target_after == pytest.approx(1000 * float(np.sqrt(np.diag(C)[idx].max())), rel=1e-3)
    assert plan.predicted.target_after < plan.predicted.target_before
    afters = [p.target_after for p in plan.presses]
    assert all(a >= b - 1e-9 for a, b in zip(afters, afters[1:], strict=False))


def test_target_names() -> None:
    assert targets.parse(None, ["a"]).kind == "localisation_p95_mm"
    assert targets.parse("focal_sigma:a", ["a"]).spec == "focal_sigma:a"
    for bad in ("focal_sigma", "focal_sigma:zz", "height", "worst_camera_height:a"):
        with pytest.raises(Exception, match="--target"):
            targets.parse(bad, ["a"])


def test_target_cli(tmp_path: Path, pixart, rig: Rig) -> None:  # type: ignore[no-untyped-def]
    rp = tmp_path / "rig.json"
    io.write_model(rp, rig)
    out = pixart(["plan", "--rig", str(rp), "-n", "1", "--target", "worst_camera_height",
                  "-o", str(tmp_path / "plan.json")])
    assert json.loads((tmp_path / "plan.json").read_text())["target"]["kind"] == "worst_camera_height"
    assert "worst_camera_height:" in out.output
    bad = pixart(["plan", "--rig", str(rp), "-n", "1", "--target", "focal_sigma:nope",
                  "-o", str(tmp_path / "p2.json")], expect=3)
    assert "--target focal_sigma:nope" in bad.output and "Traceback" not in bad.output
    assert not (tmp_path / "p2.json").exists()


def test_error_band_of_one_calibration(rig: Rig) -> None:
    """The 5/50/95 % band of one calibration's measured p95 error, against a direct Monte Carlo
    (Cholesky draws, another seed, per-height p95 of the error sizes, worst height)."""
    plan, st = stage.run(rig, None, heights_m=[0.15, 0.9], n=3)
    lo, mid, hi = plan.extra["after_error_p95_band_mm"]
    assert lo < plan.predicted.after_mm < hi
    L = np.linalg.cholesky(st.C + 1e-12 * np.eye(len(st.C)) * np.max(np.diag(st.C)))
    rng = np.random.default_rng(7)
    worst = []
    for _ in range(400):
        th = L @ rng.standard_normal(len(st.C))
        worst.append(max(float(np.percentile(1000 * np.linalg.norm(A @ th, axis=1), 95)) for _, A in st.rows))
    # 200 draws against 400: the median of a p95 scatters ~5 % between such ensembles
    assert mid == pytest.approx(float(np.median(worst)), rel=0.12)
    assert lo == pytest.approx(float(np.percentile(worst, 5)), rel=0.2)
    assert hi == pytest.approx(float(np.percentile(worst, 95)), rel=0.2)
