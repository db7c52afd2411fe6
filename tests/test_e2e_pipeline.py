"""End to end through the CLI: simulate -> capture -> filter -> merge -> job -> solve, checked
against the simulator's truth.json."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import run_cli

STAGES = ("simulate", "capture", "filter", "merge")
MISSING = [s for s in STAGES if importlib.util.find_spec(f"pixart_cli.{s}.stage") is None]


def _pipeline(tmp_path: Path, preset: str, presses: int, seed: int) -> tuple[dict, dict]:
    sim = tmp_path / "sim"
    run_cli(["simulate", "--preset", preset, "--out", sim, "--presses", str(presses), "--seed", str(seed)])
    run_cli(["capture", "--rig", sim / "rig.json", "--from-log", sim / "capture.log", "-o", tmp_path / "cap.jsonl"])
    run_cli(["filter", "--rig", sim / "rig.json", tmp_path / "cap.jsonl", "-o", tmp_path / "blinks.json"])
    run_cli(["merge", "--rig", sim / "rig.json", tmp_path / "blinks.json", "-o", tmp_path / "sets.json"])
    run_cli(["job", "--rig", sim / "rig.json", tmp_path / "sets.json", "-o", tmp_path / "job.json"])
    run_cli(["solve", tmp_path / "job.json", "-o", tmp_path / "result.json"])
    res = json.loads((tmp_path / "result.json").read_text())
    truth = json.loads((sim / "truth.json").read_text())
    return res, truth


@pytest.mark.slow
@pytest.mark.skipif(bool(MISSING), reason=f"stages not built yet: {', '.join(MISSING)}")
@pytest.mark.parametrize(("preset", "presses", "seed"), [("ceiling4", 100, 3), ("ceiling16", 300, 2)])
def test_pipeline_against_truth(tmp_path: Path, preset: str, presses: int, seed: int) -> None:
    res, truth = _pipeline(tmp_path, preset, presses, seed)
    assert res["verdict"]["status"] == "accepted"
    # the merge's stderr_px comes from the sample spread, so whitened residuals have unit variance
    # up to the spread's own uncertainty (a few samples per blink): allow a factor 2
    assert 0.5 < res["extra"]["sigma2"] < 2.0
    tc = {c["name"]: c for c in truth["cameras"]}
    est, tru, sig = [], [], []
    for c in res["cameras"]:
        t = tc[c["name"]]
        for j in (2, 3, 4, 5):   # fu fv u0 v0 within 3 reported sigma (+1 px for merge bias)
            assert abs(c["values"][j] - t["values"][j]) < 3 * c["sigma"][j] + 1.0, (c["name"], j)
        est.append(np.asarray(c["T_ref_cam"])[:3, 3])
        tru.append(np.asarray(t["T_ref_cam"])[:3, 3])
        sig.append(c["position_sigma_m"])
    est_a, tru_a = np.asarray(est), np.asarray(tru)
    # relative camera positions: remove the common offset (the frame is anchored by 0.1 m priors)
    d = (est_a - est_a.mean(0)) - (tru_a - tru_a.mean(0))
    assert np.all(np.abs(d) < 3 * np.asarray(sig) + 1e-3)
    assert np.abs(d).max() < 0.08   # REFERENCE.md section 7: up to ~65 mm sigma at ~80 presses
    # projections over each image: the solved intrinsics against the true ones, per pixel of a grid,
    # within 3 predicted sigma (correlated over the grid, so nearly all, not 99.7 %, must pass)
    z = projection_z(res, truth)
    assert np.mean(z < 3) > 0.95, np.percentile(z, [50, 90, 99])


def projection_z(res: dict, truth: dict, depth_m: float = 2.0) -> np.ndarray:
    """|solved - true| projection of camera-frame points over a 9x7 pixel grid, in units of the
    predicted sigma from the reported intrinsics covariance (J C J^T per axis): (n_cam * 63 * 2,)."""
    from pixart_cli import cameras

    tc = {c["name"]: c for c in truth["cameras"]}
    out = []
    for c in res["cameras"]:
        m = cameras.get(c["model"])
        tv = np.asarray(tc[c["name"]]["values"])
        v = np.asarray(c["values"])
        C = np.asarray(res["extra"]["intrinsics_covariance"][c["name"]])
        gu, gv = np.meshgrid(np.linspace(50, 974, 9), np.linspace(50, 718, 7))
        rays, ok = m.unproject(tv, np.c_[gu.ravel(), gv.ravel()])
        X = rays[ok] * (depth_m / rays[ok, 2:3])
        uv_true, _ = m.project(tv, X)
        uv, _, _, J = m.project_jacobian(v, X)
        var = np.einsum("nip,pq,niq->ni", J, C, J)
        out.append(np.abs(uv - uv_true).ravel() / np.sqrt(np.maximum(var.ravel(), 1e-12)))
    return np.concatenate(out)
