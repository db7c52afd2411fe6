"""Entangled intrinsic directions (solve/weak.py): one parameter held per direction, reported, and
the model still right where the data are; no holds on well-determined data."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pixart_cli import cameras
from pixart_cli.solve import weak
from pixart_cli.solve.handle import solve_handled
from pixart_cli.solver import Solution
from pixart_cli.testing import synthetic
from tests.test_solve_stereo import DATA, stereo_job
from tests.test_solve_synthetic import lab_rig, make_sets, solve_cli, true_poses


def lab(model: str, truth: list[float], start: dict[int, float], seed: int = 3
        ) -> tuple[Any, synthetic.Truth]:
    """The 4-camera lab (~45 deg field of view, 1024x768, f ~1210 px) with true intrinsics
    ``truth`` (focal lengths and centre varied per camera) and the entries ``start`` (index ->
    value) of every camera's start replaced: the held terms start away from the truth."""
    rng = np.random.default_rng(seed)
    Tc = synthetic.lab_cameras(2, 1.0, 2.7, rng)
    names = cameras.info(model).params
    values = []
    for _ in Tc:
        v = np.array(truth, dtype=float)
        for j, n in enumerate(names):
            if n in ("fx", "fy", "fu", "fv"):
                v[j] *= rng.uniform(0.98, 1.02)
            elif n in ("cx", "cy", "u0", "v0"):
                v[j] += rng.normal(0, 5)
        values.append(v)
    Tb = synthetic.board_poses(170, np.array([0.2, 0.2]), np.array([0.8, 0.8]), 0.45, 0.6, rng)
    prob, tr = synthetic.make_problem(Tc, model, values, Tb, rng, noise_px=0.15)
    for cam in prob.cameras:
        for j, val in start.items():
            cam.values[j] = val
    return prob, tr


def projection_z(sol: Solution, truth: synthetic.Truth, depth_m: float = 2.25) -> np.ndarray:
    """|solved - true| projection of camera-frame points at ``depth_m`` over a 9x7 grid spanning
    the pixels each camera observed, in units of the predicted sigma J C J^T of its free
    intrinsics (per axis; the held ones contribute nothing)."""
    idx = {n: i for i, n in enumerate(sol.param_names)}
    out = []
    for k, cam in enumerate(sol.problem.cameras):
        m = cameras.get(cam.model)
        uv_obs = np.concatenate([b.uv for b in sol.problem.blocks if b.camera == k])
        lo, hi = uv_obs.min(axis=0), uv_obs.max(axis=0)
        gu, gv = np.meshgrid(np.linspace(lo[0], hi[0], 9), np.linspace(lo[1], hi[1], 7))
        rays, ok = m.unproject(truth.values[k], np.c_[gu.ravel(), gv.ravel()])
        X = rays[ok] * (depth_m / rays[ok, 2:3])
        uv_true, _ = m.project(truth.values[k], X)
        uv, _, _, J = m.project_jacobian(cam.values, X)
        free = [j for j, p in enumerate(m.params) if f"{cam.name}.{p}" in idx]
        rows = [idx[f"{cam.name}.{m.params[j]}"] for j in free]
        C = np.asarray(sol.covariance)[np.ix_(rows, rows)]
        Jf = J[:, :, free]
        var = np.einsum("nip,pq,niq->ni", Jf, C, Jf)
        out.append(np.abs(uv - uv_true).ravel() / np.sqrt(np.maximum(var.ravel(), 1e-12)))
    return np.concatenate(out)


def check_holds(sol: Solution, holds: list[weak.Hold], truth: synthetic.Truth, param: str) -> None:
    """Every camera holds ``param`` at its start, reported; projections within 3 sigma."""
    held = {(h.camera, h.param) for h in holds}
    for k, cam in enumerate(sol.problem.cameras):
        j = cameras.info(cam.model).params.index(param)
        assert (k, param) in held, (cam.name, [h.param for h in holds if h.camera == k])
        assert cam.fixed[j] and f"{cam.name}.{param}" not in sol.param_names
        assert cam.values[j] != truth.values[k][j]   # held away from the truth
    warnings, determined = weak.report(holds, sol)
    assert {w.code for w in warnings} == {"intrinsics_entangled"}
    assert sorted(w.cameras[0] for w in warnings) == [c.name for c in sol.problem.cameras]
    for d in determined:
        assert d["held"] in weak.HOLD_PREFERENCE[d["model"]]
        names = [c["name"] for c in d["direction"]]
        assert d["held"] in names and all(abs(c["coefficient"]) <= 1 for c in d["direction"])
    assert sol.success and 0.8 < sol.sigma2 < 1.2   # the held term costs nothing at this noise
    # the held term does not make the model wrong where data exist: over the observed pixels the
    # solved projection is within 3 of its own sigmas of the true one (as |N(0,1)|: >= 95 %,
    # and no grid point beyond 5 sigma)
    z = projection_z(sol, truth)
    assert np.mean(z < 3) >= 0.95 and z.max() < 5, np.percentile(z, [50, 90, 100])


def test_kb_narrow_field_holds_k4() -> None:
    # a real lens (k's away from tan's series), started from the pinhole series: k1..k4 as theta^3..
    # theta^9 over theta < 0.4 rad are nearly collinear (conditional ratio ~1e-6): k4 is held
    prob, truth = lab("kb", [1210.0, 1210.0, 512.0, 384.0, 0.30, 0.10, 0.02, 0.005],
                      {4: 1 / 3, 5: 2 / 15, 6: 17 / 315, 7: 62 / 2835})
    sol, refix, holds = solve_handled(prob, None)
    assert refix == [] and all(h.kept for h in holds)
    for h in holds:   # flat in the image: the held solve projects as the free one
        assert h.bias is not None and h.bias < 0.5 and h.var_ratio is not None and h.var_ratio < 1.1
    check_holds(sol, holds, truth, "k4")
    # no other kind of parameter is ever held (focal lengths, centre)
    assert {h.param for h in holds} <= {"k4", "k3", "k2"}


def test_ucm_xi_trades_with_focal_length() -> None:
    # UCM at ~45 deg: xi and the focal lengths trade off (conditional ratio ~6e-5, "entangled"), but
    # unlike KB's k4 the trade shows in the projections: holding xi at its start 0 (truth 0.3)
    # moves them by ~47 of their sigmas where data exist (and the chi-square by ~240), so the hold
    # is tried, measured, released, and reported; xi stays free with an honest sigma
    prob, truth = lab("ucm", [0.3, 1210.0 * 1.3, 1210.0 * 1.3, 512.0, 384.0], {0: 0.0})
    for cam in prob.cameras:   # start from the pinhole of the same field of view
        cam.values[1:3] /= 1.3
    sol, refix, holds = solve_handled(prob, None)
    assert refix == [] and sol.success
    assert sorted((h.camera, h.param) for h in holds) == [(k, "xi") for k in range(4)]
    for h in holds:
        assert not h.kept and h.bias is not None and h.bias > weak.MAX_BIAS
        for n, slope in h.slopes.items():   # along the valley f grows with xi (f / (1 + xi) fixed)
            assert n.endswith((".fu", ".fv")) and slope is not None and slope > 0
    for k, cam in enumerate(sol.problem.cameras):
        assert not cam.fixed[0] and f"{cam.name}.xi" in sol.param_names
        i = sol.param_names.index(f"{cam.name}.xi")
        sx = np.sqrt(sol.covariance[i, i])
        assert abs(cam.values[0] - truth.values[k][0]) < 3 * sx
    warnings, determined = weak.report(holds, sol)
    assert determined == []
    assert [w.code for w in warnings] == ["intrinsics_correlated"] * 4
    assert all("xi" in w.message and "fu" in w.message for w in warnings)
    assert 0.8 < sol.sigma2 < 1.2
    z = projection_z(sol, truth)
    assert np.mean(z < 3) >= 0.95 and z.max() < 5, np.percentile(z, [50, 90, 100])


def test_eucm_keeps_its_warnings(tmp_path: Path) -> None:
    rig = lab_rig()
    sets, _ = make_sets(rig, true_poses(rig, 4), presses=60, tilted=0.6, seed=4)
    res = solve_cli(tmp_path, rig, sets)
    codes = [w["code"] for w in res["warnings"]]
    assert codes.count("alpha_beta_unobservable") == len(res["cameras"]), codes
    assert "intrinsics_entangled" not in codes and "weak_direction" not in codes
    comb = res["extra"]["determined_combinations"]
    assert [d["name"] for d in comb] == ["alpha*beta"] * len(res["cameras"])
    for d in res["extra"]["determined"]:
        assert d["held"] == "beta" and d["combination"] == "alpha*beta" and d["sigma"] > 0
    for c in res["cameras"]:
        assert c["fixed"] == ["beta"] and c["sigma"][1] is None


@pytest.mark.skipif(not (DATA / "left01.jpg").exists(), reason=f"{DATA} not present")
def test_well_determined_radtan_stereo_holds_nothing(tmp_path: Path) -> None:
    from pixart_cli.solve.stage import run

    res = run(stereo_job(str(DATA)), tmp_path)
    assert res.extra["determined"] == []
    assert not [w for w in res.warnings if w.code in ("intrinsics_entangled", "weak_direction")]
    for c in res.cameras:
        assert c.fixed == [] and all(s is not None for s in c.sigma)


def job_of(prob: Any, truth: synthetic.Truth, folder: Path) -> dict[str, Any]:
    """The synthetic problem as a job (the layout ``pixart job`` writes): camera 0 constant at its
    true pose, the others started at their perturbed poses, one ir_data block per camera."""
    import json

    from pixart_cli import geometry

    K = len(prob.sequences[0].T)
    data: list[list[dict[str, Any]]] = [[] for _ in range(K)]
    for b in prob.blocks:
        name = prob.cameras[b.camera].name
        for f in np.unique(b.frame):
            m = b.frame == f
            pts: list[list[float] | None] = [None] * len(synthetic.LAB_BOARD)
            for p, uv in zip(b.point[m], b.uv[m], strict=True):
                pts[int(p)] = [float(uv[0]), float(uv[1])]
            data[int(f)].append({"camera": name, "points": pts,
                                 "stderr": [None if q is None else 0.15 for q in pts]})
    (folder / "job_data.json").write_text(json.dumps(data))
    obj = {"type": "ir_board", "points": synthetic.LAB_BOARD.tolist()}
    return {
        "transformations": [{"name": "T_ref_board", "global": False, "constant": False, "prior": False}]
        + [{"name": f"T_ref_{p.name}", "global": True, "constant": k == 0, "prior": True,
            "value": geometry.format_transform(truth.T_world_cam[0] if k == 0 else p.T, 6)}
           for k, p in enumerate(prob.poses)],
        "cameras": [{"name": c.name, "type": c.model, "constant": False,
                     "value": [float(v) for v in c.values], "image_width": 1024, "image_height": 768}
                    for c in prob.cameras],
        "data": [{"type": "ir_data", "camera": c.name,
                  "transform_chain": [{"name": f"T_ref_{c.name}", "direct": False},
                                      {"name": "T_ref_board", "direct": True}],
                  "init": "T_ref_board", "parameters": [], "object": obj, "image_width": 1024,
                  "image_height": 768, "data_file": "job_data.json"} for c in prob.cameras],
    }


def test_kb_result_reports_the_hold(tmp_path: Path) -> None:
    """Through the stage (job, initialisation, result): the held k4 has a null sigma, sits in the
    camera's fixed list, and extra.determined and the warnings describe it."""
    from pixart_cli.solve.stage import run

    prob, truth = lab("kb", [1210.0, 1210.0, 512.0, 384.0, 0.30, 0.10, 0.02, 0.005],
                      {4: 1 / 3, 5: 2 / 15, 6: 17 / 315, 7: 62 / 2835}, seed=5)
    res = run(job_of(prob, truth, tmp_path), tmp_path)
    assert res.verdict.status == "accepted"
    det = {(d["camera"], d["held"]): d for d in res.extra["determined"]}
    codes = [w.code for w in res.warnings]
    assert "weak_direction" not in codes
    for c in res.cameras:
        assert "k4" in c.fixed and c.sigma[c.params.index("k4")] is None
        assert c.values[c.params.index("k4")] == pytest.approx(62 / 2835)
        for p in c.fixed:   # every held parameter is explained, and only distortion terms are held
            assert p in ("k2", "k3", "k4") and (c.name, p) in det
        for j, p in enumerate(c.params):
            assert (c.sigma[j] is None) == (p in c.fixed)
        d = det[(c.name, "k4")]
        assert d["combination"] is None and d["held_value"] == pytest.approx(62 / 2835)
        assert {x["name"] for x in d["direction"]} >= {"k3", "k4"}
        assert any(w.code == "intrinsics_entangled" and w.cameras == [c.name] for w in res.warnings)


def test_eucm_pinhole_lens_at_the_bound_is_held_and_right() -> None:
    """EUCM beta is held first and tested after (solve/handle.py): on a lens that is a pinhole
    (true alpha 0, started at 0.3) the held solve drives alpha to its bound or near it, the check
    then holds alpha at 0 where it sits there (``alpha_zero``, re-solved) and beta elsewhere
    (``alpha_beta``); whatever the mix, every camera ends with beta held, the solve converges at the
    noise, and the projections over the observed pixels are within 3 of their sigmas of the truth."""
    prob, truth = lab("eucm", [0.0, 1.0, 1210.0, 1210.0, 512.0, 384.0], {0: 0.3}, seed=5)
    sol, refix, holds = solve_handled(prob, None)
    reasons = dict(refix)
    assert sorted(reasons) == list(range(len(prob.cameras))), refix
    assert set(reasons.values()) <= {"alpha_zero", "alpha_beta"}
    for k, cam in enumerate(sol.problem.cameras):
        assert cam.fixed[1], cam.name                       # beta held everywhere
        if reasons[k] == "alpha_zero":
            assert cam.fixed[0] and cam.values[0] == 0.0
        else:
            assert not cam.fixed[0] and cam.values[0] < 0.05
    assert all(h.kept for h in holds if h.camera in {k for k, why in refix if why == "alpha_beta"})
    assert sol.success and 0.8 < sol.sigma2 < 1.2
    z = projection_z(sol, truth)
    assert np.mean(z < 3) >= 0.95 and z.max() < 5, np.percentile(z, [50, 90, 100])


@pytest.mark.parametrize("seed", [5, 2])
def test_eucm_alpha_zero_resolve_starts_at_the_held_minimum(seed: int) -> None:
    """When no hold is released and only alpha at 0 is added, the re-solve (solve/handle.py)
    starts at the held solve's minimum, where alpha already sits at its bound, not at the check's
    state (the kept holds' beta moved along their valleys, then put back): its initial cost is its
    final one to 1e-9 (from the check's state it was 5e-5 above on seed 5; 6 of 7 iterations were
    spent coming back on the 16-camera quarter hour), at the same minimum."""
    prob, _ = lab("eucm", [0.0, 1.0, 1210.0, 1210.0, 512.0, 384.0], {0: 0.3}, seed=seed)
    sol, refix, holds = solve_handled(prob, None)
    assert any(why == "alpha_zero" for _, why in refix) and all(h.kept for h in holds)
    assert sol.success
    assert abs(sol.initial_cost - sol.final_cost) <= 1e-9 * sol.final_cost
