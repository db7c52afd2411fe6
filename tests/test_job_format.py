"""The visgeom job format: transform values, chain composition, bad jobs, pixart job round trip.

Transform values and chains are checked against an independent implementation: observations are
synthesised with scipy's Rotation and plain matrix products following REFERENCE.md section 4
(``X_cam = T1' ... Tn' X_board``, ``Ti' = Ti`` or its inverse), then solved with zero noise: a wrong
format or composition order cannot reach a zero residual.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pixart_cli import io
from tests.conftest import run_cli
from tests.test_solve_synthetic import lab_rig, make_sets, true_poses

PINHOLE = [800.0, 810.0, 320.0, 240.0]


def _value(fmt: int, R: np.ndarray, t: np.ndarray) -> list[float]:
    """A transform in visgeom format ``fmt``, written with scipy (independent of pixart_cli)."""
    if fmt == 3:
        return [float(t[0]), float(t[1]), float(Rotation.from_matrix(R).as_euler("xyz")[2])]
    if fmt == 6:
        return [*map(float, t), *map(float, Rotation.from_matrix(R).as_rotvec())]
    if fmt == 7:
        return [*map(float, t), *map(float, Rotation.from_matrix(R).as_quat())]
    return [float(x) for x in np.hstack([R, t[:, None]]).ravel()]


def _T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _chain_job(fmt: int, tmp: Path, directs: tuple[bool, bool]) -> tuple[dict[str, Any], list[np.ndarray]]:
    rng = np.random.default_rng(fmt)
    if fmt == 3:
        RA = Rotation.from_euler("z", 0.7).as_matrix()
        tA = np.array([0.3, -0.2, 0.0])
    else:
        RA = Rotation.from_rotvec(rng.normal(0, 0.4, 3)).as_matrix()
        tA = rng.normal(0, 0.3, 3)
    RB = Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix()
    tB = np.array([0.05, 0.02, -0.01])
    TA, TB = _T(RA, tA), _T(RB, tB)
    board = np.array([[0, 0, 0], [0.3, 0, 0], [0.3, 0.2, 0], [0, 0.2, 0], [0.15, 0.1, 0], [0.1, 0.05, 0]])
    frames, seqT = [], []
    for _ in range(25):
        # S maps into A's output frame; choose S so the board sits ~1.5 m in front of the camera
        Rc = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix()
        T_cam_board = _T(Rc, np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), 1.5]))
        Aprime = TA if directs[0] else np.linalg.inv(TA)
        Bprime = TB if directs[1] else np.linalg.inv(TB)
        S = np.linalg.inv(Aprime) @ T_cam_board @ np.linalg.inv(Bprime)
        seqT.append(S)
        Xc = (T_cam_board[:3, :3] @ board.T).T + T_cam_board[:3, 3]
        uv = np.c_[PINHOLE[0] * Xc[:, 0] / Xc[:, 2] + PINHOLE[2], PINHOLE[1] * Xc[:, 1] / Xc[:, 2] + PINHOLE[3]]
        frames.append([{"camera": "c", "points": uv.tolist()}])
    (tmp / "d.json").write_text(json.dumps(frames))
    job = {
        "transformations": [
            {"name": "A", "global": True, "constant": True, "prior": True, "value": _value(fmt, RA, tA)},
            {"name": "S", "global": False, "constant": False, "prior": False},
            {"name": "B", "global": True, "constant": True, "prior": True, "value": _value(6, RB, tB)},
        ],
        "cameras": [{"name": "c", "type": "pinhole", "constant": False, "value": [700, 700, 300, 250]}],
        "data": [{"type": "ir_data", "camera": "c", "init": "S", "parameters": [],
                  "transform_chain": [{"name": "A", "direct": directs[0]}, {"name": "S", "direct": True},
                                      {"name": "B", "direct": directs[1]}],
                  "object": {"type": "board", "points": board[:, :2].tolist()},
                  "image_width": 640, "image_height": 480, "data_file": "d.json"}],
    }
    return job, seqT


@pytest.mark.parametrize("fmt", [3, 6, 7, 12])
@pytest.mark.parametrize("directs", [(False, True), (True, False)])
def test_transform_formats_and_chains(tmp_path: Path, fmt: int, directs: tuple[bool, bool]) -> None:
    from pixart_cli.solve.stage import run

    job, seqT = _chain_job(fmt, tmp_path, directs)
    res = run(job, tmp_path)
    assert res.rms_px is not None and res.rms_px < 1e-5   # exact data, exact model
    assert np.allclose(res.cameras[0].values, PINHOLE, atol=1e-4)
    for bp in res.board_poses:
        assert np.allclose(bp.T_ref_board, seqT[bp.press], atol=1e-6)


def _good_job(tmp: Path) -> dict[str, Any]:
    job, _ = _chain_job(6, tmp, (False, True))
    return job


BAD = {
    "unknown camera type": (lambda j: j["cameras"][0].update(type="fisheye9"), "unknown camera model"),
    "wrong value count": (lambda j: j["cameras"][0].update(value=[1, 2, 3]), "expected 4 numbers"),
    "chain without sequence": (lambda j: j["data"][0].update(transform_chain=[{"name": "A", "direct": True}]),
                               "exactly one sequence"),
    "missing data file": (lambda j: j["data"][0].update(data_file="nope.json"), "nope.json: no such file"),
    "constant without prior": (lambda j: j["transformations"][0].update(prior=False), "no prior"),
    "odometry block": (lambda j: j["data"].append({"type": "odometry", "transform": "A"}), "not supported"),
    "transform value count": (lambda j: j["transformations"][0].update(value=[1, 2, 3, 4]), "3, 6, 7 or 12"),
    "constant sequence with null": (lambda j: j["transformations"][1].update(
        constant=True, prior=True, value=[None] * 25), "needs every value"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_jobs_exit_3(tmp_path: Path, case: str) -> None:
    job = _good_job(tmp_path)
    edit, text = BAD[case]
    edit(job)
    (tmp_path / "job.json").write_text(json.dumps(job))
    out = run_cli(["solve", tmp_path / "job.json", "-o", tmp_path / "r.json"], expect=3)
    lines = out.output.strip().splitlines()
    assert len(lines) == 1 and text in lines[0] and "job.json" in lines[0], lines
    assert not (tmp_path / "r.json").exists()


def test_not_json_exit_3(tmp_path: Path) -> None:
    (tmp_path / "job.json").write_text("{transformations: [")
    out = run_cli(["solve", tmp_path / "job.json", "-o", tmp_path / "r.json"], expect=3)
    assert "not valid JSON" in out.output and len(out.output.strip().splitlines()) == 1


def test_job_round_trip(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    rig = lab_rig()
    poses = true_poses(rig, 11)
    sets, _ = make_sets(rig, poses, presses=50, seed=11)
    io.write_model(tmp_path / "rig.json", rig)
    io.write_model(tmp_path / "sets.json", sets)
    sub = tmp_path / "jobs"
    run_cli(["job", "--rig", tmp_path / "rig.json", tmp_path / "sets.json", "-o", sub / "job.json"])
    assert (sub / "job_data.json").exists()
    out = run_cli(["validate", sub / "job.json"])
    assert "valid visgeom job" in out.output
    job = json.loads((sub / "job.json").read_text())
    data = json.loads((sub / "job_data.json").read_text())
    # one entry per press in every data file; every observation of the sets in one of them (those
    # with unseen LEDs in blocks and files of their own, docs/visgeom.md), no null anywhere
    assert len(data) == 50
    files = {b["data_file"] for b in job["data"]}
    tables = [json.loads((sub / n).read_text()) for n in files]
    assert all(len(t) == 50 for t in tables)
    assert sum(len(f) for t in tables for f in t) == len(sets.observations)
    assert "null" not in (sub / "job.json").read_text() + "".join((sub / n).read_text() for n in files)
    assert {b["camera"] for b in job["data"]} == {c.name for c in rig.cameras}
    # the data file is found beside the job, whatever the working directory
    monkeypatch.chdir(tmp_path)
    out = run_cli(["-v", "solve", "jobs/job.json", "-o", "result.json"])
    # -v: the visgeom-style summary names both RMS conventions; then the one summary line
    assert "per point (OpenCV)" in out.output and "per coordinate (visgeom" in out.output
    assert out.output.strip().splitlines()[-1].startswith("solve: result.json: accepted")
    res = json.loads((tmp_path / "result.json").read_text())
    assert res["job"]["cameras"][0]["value"] == res["cameras"][0]["values"]
    prov = {Path(i["path"]).name: i["sha256"] for i in res["provenance"]["inputs"]}
    assert prov["job_data.json"] == io.sha256_file(sub / "job_data.json") and prov["job.json"]
    from pixart_cli.models.result import Result
    from pixart_cli.solve.stage import solved_job
    sj = solved_job(Result.model_validate(res))
    tr = {t["name"]: t for t in sj["transformations"]}
    T = np.asarray(res["cameras"][1]["T_ref_cam"])
    assert np.allclose(_parse6(tr["T_ref_cam01"]["value"]), T, atol=1e-9)
    # --init-from: the earlier result's values start the next job, the rig's guesses stay the priors
    run_cli(["job", "--rig", "rig.json", "sets.json", "-o", "job2.json", "--init-from", "result.json"])
    job2 = json.loads((tmp_path / "job2.json").read_text())
    assert job2["cameras"][2]["value"] == res["cameras"][2]["values"]
    assert job2["transformations"][1]["prior_value"] == rig.cameras[0].pose_guess.value  # type: ignore[union-attr]


def _parse6(v: list[float]) -> np.ndarray:
    return _T(Rotation.from_rotvec(v[3:]).as_matrix(), np.asarray(v[:3]))


def test_null_points_and_stderr(tmp_path: Path) -> None:
    """A null point is skipped; stderr weights the residuals (whitened); a missing stderr takes the
    median of the known ones."""
    from pixart_cli.solve.jobio import parse

    job = _good_job(tmp_path)
    frames = json.loads((tmp_path / "d.json").read_text())
    frames[0][0]["points"][2] = None
    frames[0][0]["stderr"] = [0.5] * 6
    frames[1][0]["stderr"] = [0.2, None, 0.2, 0.2, 0.2, 0.2]
    (tmp_path / "d.json").write_text(json.dumps(frames))
    pj = parse(job, tmp_path)
    b = pj.blocks[0]
    assert len(b.frame) == 25 * 6 - 1
    assert np.all(b.sigma[b.frame == 0] == 0.5)
    # no stderr given: the median of the known ones (5 x 0.5 and 5 x 0.2 -> 0.35 px), not 1 px
    s1 = b.sigma[b.frame == 1]
    assert np.allclose(s1, [0.2, 0.35, 0.2, 0.2, 0.2, 0.2])
    assert np.allclose(b.sigma[b.frame == 2], 0.35)
    assert 2 not in set(b.point[b.frame == 0])


def test_floor_constrained_boards(tmp_path: Path) -> None:
    """--floor: the board sequence is [x, y, theta] at the rig's board height (3 DoF per press)."""
    rig = lab_rig()
    poses = true_poses(rig, 12)
    sets, boards = make_sets(rig, poses, presses=40, tilted=0.0, seed=12)
    io.write_model(tmp_path / "rig.json", rig)
    io.write_model(tmp_path / "sets.json", sets)
    run_cli(["job", "--rig", tmp_path / "rig.json", tmp_path / "sets.json", "-o", tmp_path / "job.json",
             "--floor"])
    job = json.loads((tmp_path / "job.json").read_text())
    assert job["transformations"][0]["height_m"] == 0.45
    run_cli(["validate", tmp_path / "job.json"])
    from click.testing import CliRunner

    from pixart_cli.cli import cli
    got = CliRunner().invoke(cli, ["solve", str(tmp_path / "job.json"), "-o", str(tmp_path / "r.json")])
    assert got.exit_code in (0, 4), got.output   # flat-only data may stop at the iteration limit
    res = json.loads((tmp_path / "r.json").read_text())
    assert "floor plane" in res["reference_frame"]
    dist = []
    for bp in res["board_poses"]:
        T = np.asarray(bp["T_ref_board"])
        assert abs(T[2, 3] - 0.45) < 1e-9 and abs(abs(T[2, 2]) - 1) < 1e-9   # flat at the height
        dist.append(np.linalg.norm(T[:2, 3] - boards[bp["press"]][:2, 3]))
    # the solved poses are near the truth: the frame is anchored by 0.1 m / 0.2 rad priors only
    assert float(np.median(dist)) < 0.1
    sj = res["job"]["transformations"][0]["value"]
    assert all(len(v) == 3 for v in sj)   # written back in visgeom's 3-value format


@pytest.mark.parametrize("model", sorted(__import__("pixart_cli.cameras", fromlist=["MODELS"]).MODELS))
def test_every_registry_model_as_camera_type(tmp_path: Path, model: str) -> None:
    """Any registry model works as a job camera ``type``: exact synthetic views of a 5x4 grid at
    varied poses, start 3 % off in focal length; the solve returns to the truth at ~zero residual."""
    from pixart_cli import cameras
    from pixart_cli.solve.stage import run

    cam = cameras.get(model)
    truth = cam.from_pinhole(800.0, 810.0, 320.0, 240.0)
    rng = np.random.default_rng(7)
    gx, gy = np.meshgrid(np.arange(5) * 0.05, np.arange(4) * 0.05)
    board = np.c_[gx.ravel(), gy.ravel(), np.zeros(20)]
    frames = []
    for _ in range(20):
        R = Rotation.from_rotvec(rng.normal(0, 0.35, 3)).as_matrix()
        t = np.array([rng.uniform(-0.15, 0.05), rng.uniform(-0.1, 0.0), rng.uniform(0.6, 0.9)])
        uv, ok = cam.project(truth, (R @ board.T).T + t)
        assert ok.all()
        frames.append([{"camera": "c", "points": uv.tolist()}])
    (tmp_path / "d.json").write_text(json.dumps(frames))
    start = np.array(truth, dtype=float)
    names = list(cam.params)
    for p in ("fx", "fu", "fy", "fv"):
        if p in names:
            start[names.index(p)] *= 1.03
    job = {"transformations": [{"name": "S", "global": False, "constant": False, "prior": False}],
           "cameras": [{"name": "c", "type": model, "constant": False, "value": start.tolist()}],
           "data": [{"type": "ir_data", "camera": "c", "init": "S", "parameters": [],
                     "transform_chain": [{"name": "S", "direct": True}],
                     "object": {"points": board.tolist()}, "data_file": "d.json"}],
           "loss": "linear"}
    res = run(job, tmp_path)
    assert res.rms_px is not None and res.rms_px < 1e-3
    fx = names.index("fx") if "fx" in names else names.index("fu")
    assert abs(res.cameras[0].values[fx] - truth[fx]) < 0.05


@pytest.mark.parametrize(("stiffness", "stays"), [(1e6, True), (1e-3, False)])
def test_transformation_prior_block(tmp_path: Path, stiffness: float, stays: bool) -> None:
    """visgeom's transformation_prior {transform, stiffness}: sigma = 1/stiffness around the value.
    Two cameras, the second's pose A = T_cam1_cam2 given 2 cm off: a stiff prior holds it there, a
    weak one lets the (exact) views put it back at the truth."""
    from pixart_cli.solve.stage import run

    rng = np.random.default_rng(3)
    A = _T(Rotation.from_rotvec([0.0, 0.1, 0.0]).as_matrix(), np.array([0.3, 0.0, 0.0]))
    board = np.c_[np.mgrid[0:4, 0:3].reshape(2, -1).T * 0.05, np.zeros(12)]
    frames = []
    for _ in range(15):
        S = _T(Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix(),
               np.array([rng.uniform(0.0, 0.2), rng.uniform(-0.1, 0.1), 1.2]))
        entry = []
        for name, T in (("c1", S), ("c2", np.linalg.inv(A) @ S)):
            Xc = (T[:3, :3] @ board.T).T + T[:3, 3]
            uv = np.c_[PINHOLE[0] * Xc[:, 0] / Xc[:, 2] + PINHOLE[2], PINHOLE[1] * Xc[:, 1] / Xc[:, 2] + PINHOLE[3]]
            entry.append({"camera": name, "points": uv.tolist()})
        frames.append(entry)
    (tmp_path / "d.json").write_text(json.dumps(frames))
    off = _value(6, A[:3, :3], A[:3, 3] + [0.0, 0.02, 0.0])

    def blk(cam: str, chain: list[dict[str, Any]]) -> dict[str, Any]:
        return {"type": "ir_data", "camera": cam, "init": "none", "parameters": [], "transform_chain": chain,
                "object": {"points": board.tolist()}, "data_file": "d.json"}
    job = {"transformations": [{"name": "S", "global": False, "constant": False, "prior": False},
                               {"name": "A", "global": True, "constant": False, "prior": True, "value": off}],
           "cameras": [{"name": n, "type": "pinhole", "constant": True, "value": PINHOLE} for n in ("c1", "c2")],
           "data": [blk("c1", [{"name": "S", "direct": True}]),
                    blk("c2", [{"name": "A", "direct": False}, {"name": "S", "direct": True}]),
                    {"type": "transformation_prior", "transform": "A", "stiffness": [stiffness] * 6}],
           "loss": "linear"}
    res = run(job, tmp_path)
    t = np.asarray(res.cameras[1].T_ref_cam)[:3, 3]
    target = np.asarray(off[:3]) if stays else A[:3, 3]
    assert np.linalg.norm(t - target) < 1e-4
    assert (res.rms_px or 0) > 0.1 if stays else (res.rms_px or 0) < 1e-4


def test_validate_accepts_visgeom_odometry_but_solve_refuses(tmp_path: Path) -> None:
    job = _good_job(tmp_path)
    job["data"].append({"type": "odometry", "transform": "S", "err_v": 0.1, "err_w": 0.1, "lambda": 1,
                        "value": [[0, 0, 0, 0, 0, 0]], "init": False, "anchor": True})
    (tmp_path / "job.json").write_text(json.dumps(job))
    assert "valid visgeom job" in run_cli(["validate", tmp_path / "job.json"]).output
    out = run_cli(["solve", tmp_path / "job.json", "-o", tmp_path / "r.json"], expect=3)
    assert "data[1]: 'odometry' blocks are not supported" in out.output


def test_intrinsic_prior_and_fixing(tmp_path: Path) -> None:
    """values_sigma: a tight prior holds fx at its (wrong) value; fixed: cx never moves; the free
    fy still returns to the truth of the exact views."""
    from pixart_cli.solve.stage import run

    job = _good_job(tmp_path)
    job["cameras"][0].update(value=[780.0, 790.0, 322.0, 250.0], values_sigma=[1e-6, None, None, None],
                             fixed=["cx"])
    res = run(job, tmp_path)
    fx, fy, cx, _ = res.cameras[0].values
    assert abs(fx - 780.0) < 1e-3 and cx == 322.0
    assert res.cameras[0].sigma[2] is None and res.cameras[0].fixed == ["cx"]
    assert abs(fy - PINHOLE[1]) < 0.05 * PINHOLE[1]   # pulled toward 810 by the views (fx is off)
    assert (res.rms_px or 0) > 0.01                    # the held values cost residual


def test_sequence_values_with_null_start_there(tmp_path: Path) -> None:
    """Extension: a sequence with ``prior: true`` starts each index from its value, ``null`` = not
    solved, initialised from the data (what a solved job writes for a press the solve did not use).
    The given values here are wrong by 5 cm for index 3 and the solve still ends at the exact poses;
    null indices are initialised by PnP."""
    from pixart_cli.solve.stage import run

    job, seqT = _chain_job(6, tmp_path, (False, True))
    vals: list[list[float] | None] = [_value(6, T[:3, :3], T[:3, 3]) for T in seqT]
    vals[0] = vals[7] = None
    moved = seqT[3].copy()
    moved[:3, 3] += 0.05
    vals[3] = _value(6, moved[:3, :3], moved[:3, 3])
    job["transformations"][1].update(prior=True, value=vals)
    (tmp_path / "job.json").write_text(json.dumps(job))
    assert "valid visgeom job" in run_cli(["validate", tmp_path / "job.json"]).output
    res = run(job, tmp_path)
    assert res.rms_px is not None and res.rms_px < 1e-5
    assert {bp.press for bp in res.board_poses} == set(range(25))
    for bp in res.board_poses:
        assert np.allclose(bp.T_ref_board, seqT[bp.press], atol=1e-6)


def test_solved_job_keeps_the_intrinsic_prior(tmp_path: Path) -> None:
    """The solved job replaces ``value`` by the solution and keeps the values_sigma prior's mean in
    ``prior_value``: re-solving it is the same problem (fx stays held at 780 by its prior).

    Outlier rejection is off: the prior holds fx away from the data's value, so the studentized
    rule flags 2 of 148 points, and the job (which does not record rejections) brings them back;
    the property under test is that the solved job starts at its own solution."""
    from pixart_cli.solve.stage import run, solved_job

    job = _good_job(tmp_path)
    job["cameras"][0].update(value=[780.0, 790.0, 322.0, 250.0], values_sigma=[1e-6, None, None, None])
    first = run(job, tmp_path, outlier_sigma=0)
    sj = solved_job(first)
    assert sj["cameras"][0]["prior_value"] == [780.0, 790.0, 322.0, 250.0]
    assert sj["cameras"][0]["value"] == first.cameras[0].values
    again = run(sj, tmp_path, outlier_sigma=0)
    assert np.allclose(again.cameras[0].values, first.cameras[0].values, rtol=0, atol=1e-6)
    assert again.convergence.iterations <= 3   # from its own solution
