"""pixart against the real visgeom (issue 15): what visgeom's ``calib`` printed for a few jobs is
kept in tests/data/visgeom/ (README there: visgeom commit, local edits, commands), so these tests
compare without building visgeom. And the structural rules that let visgeom load pixart's jobs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pixart_cli import cameras, geometry, io
from pixart_cli.formats.visgeom import for_visgeom, init_corners
from pixart_cli.solve.stage import run

DATA = Path(__file__).parent / "data" / "visgeom"
SAMPLES = Path(__file__).parent.parent / "samples"
FISHEYE = ["eucm_7poses", "eucm_9poses_beta09", "eucm_7poses_beta12", "ucm_8poses"]


def _load(folder: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    return json.loads((folder / "job.json").read_text()), json.loads((folder / "visgeom.json").read_text())


@pytest.mark.parametrize("name", FISHEYE)
def test_fisheye_job_reaches_visgeoms_minimum(name: str) -> None:
    """visgeom-style single-camera ir_data jobs (7-9 poses, 0.05-0.1 px noise, beta 0.9-1.2): pixart's
    cost equals visgeom's final cost (visgeom prints 7 digits: 1e-6 relative; the issue asks 1 %),
    no intrinsic is held (the data measure beta: holding it raised the cost by 37-207 noise-units),
    every intrinsic within 0.02 of pixart's sigma of visgeom's printed value (6 significant digits:
    fu 420.915 is +-0.0005 px against a sigma of 0.46 px), and within 3 sigma of the truth (both
    tools: the worst is fv of eucm_7poses at 2.2 sigma, the same for visgeom)."""
    job, vis = _load(DATA / name)
    truth = json.loads((DATA / name / "truth.json").read_text())
    res = run(job, DATA / name)
    cost = res.convergence.final_cost
    assert cost is not None
    assert abs(cost / vis["cost_final"] - 1) < 1e-6
    cam = res.cameras[0]
    assert cam.fixed == []
    assert all(t["kept"] is False and t["decided_by"] == "chi2" for t in res.extra["hold_tests"])
    sig = np.array([np.nan if s is None else s for s in cam.sigma])
    assert np.all(np.isfinite(sig))
    got = np.asarray(cam.values)
    assert np.all(np.abs(got - np.asarray(vis["intrinsics"]["cam"])) < 0.02 * sig)
    assert np.all(np.abs(got - np.asarray(truth["values"])) < 3 * sig)


def _visgeom_prior_cost(job: dict[str, Any], folder: Path, x: np.ndarray, weighting: str) -> float:
    """visgeom's cost of the prior_pi job at camera pose ``x`` (6 numbers, T_cam_ref) written out
    from visgeom's source (calib_cost_functions.cpp, TransformationPrior): projection residuals in
    px plus stiffness * [t - t_p, J_l(r_p) log(R R_p^T)]; ``weighting`` 'log' uses log(R_p^T R)."""
    m = cameras.get("eucm")
    vals = np.asarray(job["cameras"][0]["value"])
    X = np.asarray(job["data"][1]["object"]["points"])
    boards = [geometry.parse_transform(v) for v in job["transformations"][1]["value"]]
    frames = json.loads((folder / "data.json").read_text())
    pv = np.asarray(job["transformations"][0]["value"])
    s = np.asarray(job["data"][0]["stiffness"], dtype=float)
    T = geometry.parse_transform(x)
    r = [m.project(vals, geometry.transform(T @ B, X))[0] - np.asarray(f[0]["points"]) for B, f in zip(boards, frames,
                                                                                                    strict=True)]
    Rp = geometry.rotvec_to_matrix(pv[3:])
    phi = geometry.matrix_to_rotvec(Rp.T @ T[:3, :3])
    rot = geometry.so3_left_jacobian(pv[3:]) @ Rp @ phi if weighting == "visgeom" else phi
    prior = s * np.r_[T[:3, 3] - pv[:3], rot]
    return 0.5 * (sum(float(np.sum(e ** 2)) for e in r) + float(np.sum(prior ** 2)))


def _pose_diff(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    Ta, Tb = geometry.parse_transform(a), geometry.parse_transform(b)
    ang = np.linalg.norm(geometry.matrix_to_rotvec(Ta[:3, :3].T @ Tb[:3, :3]))
    return float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3])), float(ang)


def test_transformation_prior_weighted_as_visgeom(tmp_path: Path) -> None:
    """A camera pose with a transformation_prior near pi (|r_p| = 3.119) competing with 6 known
    boards. The formula of docs/job_solve.md reproduces visgeom's printed cost at its printed pose
    (131.3939; 1e-5 relative, the pose is printed to 6 digits); pixart's default (visgeom's
    weighting) minimises that cost: lower than where visgeom stops (129.10 vs 131.39; visgeom's Ceres
    uses a constant Jacobian that leaves out d(error)/d(pose), so it stops off its own minimum) and
    closer to visgeom's pose (0.63 mm, 0.15 deg) than the whitened-log form (1.1 mm, 0.26 deg)."""
    folder = DATA / "prior_pi"
    job, vis = _load(folder)
    xv = np.asarray(vis["globals"]["xiCam"])
    assert abs(_visgeom_prior_cost(job, folder, xv, "visgeom") / vis["cost_final"] - 1) < 1e-5
    T_of = {}
    for weighting in ("visgeom", "log"):
        j = json.loads(json.dumps(job))
        if weighting == "log":
            j["data"][0]["weighting"] = "log"
        res = run(j, folder)
        T_cam_ref = geometry.invert(np.asarray(res.cameras[0].T_ref_cam))
        T_of[weighting] = np.asarray(geometry.format_transform(T_cam_ref, 6))
        own = _visgeom_prior_cost(job, folder, T_of[weighting], weighting)
        assert abs(own / (res.convergence.final_cost or 0) - 1) < 1e-9   # the cost pixart minimised
    best = _visgeom_prior_cost(job, folder, T_of["visgeom"], "visgeom")
    assert best < vis["cost_final"]
    dv, dl = _pose_diff(T_of["visgeom"], xv), _pose_diff(T_of["log"], xv)
    assert dv[0] < 1e-3 and dv[1] < np.radians(0.2)
    assert dv[0] < dl[0] and dv[1] < dl[1]


def test_samples_export_is_the_same_problem_for_visgeom() -> None:
    """``pixart export --format visgeom`` of the samples' solution, solved by the real visgeom: its
    initial cost (pixart's solution, unweighted px, every point visgeom reads) equals pixart's cost of
    the same points (7.715893; 1e-6 relative); visgeom then lowers it by 1.0 % to 7.6387 with beta
    free (pixart holds it: only alpha*beta is determined) and no priors (visgeom does not read
    prior_sigma_*): its focal lengths stay within 0.2 of pixart's sigma (14-25 px) and the camera
    baselines (gauge-free) within 1 cm."""
    folder = DATA / "samples_export"
    job, vis = _load(folder)
    res = run(job, folder)
    visible = {b["camera"]: b for b in job["data"] if b["type"] == "ir_data"}
    assert set(visible) == {c.name for c in res.cameras}
    skipped = set()
    for b in job["data"]:
        if b["type"] == "pixart_ir_data":
            for f, entry in enumerate(json.loads((folder / b["data_file"]).read_text())):
                skipped |= {(f, ob["camera"]) for ob in entry}
    cost = 0.5 * float(sum(r.du ** 2 + r.dv ** 2 for r in res.residuals or [] if (r.press, r.camera) not in skipped))
    assert abs(cost / vis["cost_initial"] - 1) < 1e-6
    assert 0.97 < vis["cost_final"] / vis["cost_initial"] < 1.0
    pos = {}
    for c in res.cameras:
        fu_sigma = c.sigma[2]
        assert fu_sigma is not None
        assert abs(vis["intrinsics"][c.name][2] - c.values[2]) < 0.2 * fu_sigma
        pos[c.name] = (np.asarray(c.T_ref_cam)[:3, 3], geometry.parse_transform(vis["globals"][f"T_ref_{c.name}"])[:3, 3])
    names = sorted(pos)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            d_pixart = np.linalg.norm(pos[a][0] - pos[b][0])
            d_visgeom = np.linalg.norm(pos[a][1] - pos[b][1])
            assert abs(d_pixart - d_visgeom) < 0.01


def test_samples_job_visgeom_from_its_own_start() -> None:
    """``pixart job`` of the samples loads and runs in the real visgeom (before issue 15 it
    segfaulted on null points, then aborted on init of a prior transform); from its own start and
    with nothing held it does not converge in its 1000 iterations (cost 14.60, beta at its bounds),
    twice pixart's minimum of the same points (7.716)."""
    folder = DATA / "samples_job"
    _, vis = _load(folder)
    assert vis["exit_code"] == 0 and vis["n_residuals"] == 1152
    ex = json.loads((DATA / "samples_export" / "visgeom.json").read_text())
    assert vis["cost_final"] > 1.5 * ex["cost_initial"]


def _rules(job: dict[str, Any], files: dict[str, Any]) -> None:
    """What the real visgeom needs of a job (docs/visgeom.md)."""
    text = json.dumps(job) + "".join(json.dumps(v) for v in files.values())
    assert "null" not in text and "NaN" not in text
    trans = {t["name"]: t for t in job["transformations"]}
    lengths = set()
    for t in job["transformations"]:
        if t["constant"]:
            assert t["prior"]
        if not t["global"] and t["prior"]:
            lengths.add(len(t["value"]))
    frames = {len(v) for v in files.values()}
    assert len(frames) == 1
    assert all(n >= next(iter(frames)) for n in lengths)
    for blk in job["data"]:
        if blk["type"] not in ("ir_data", "pixart_ir_data"):
            continue
        init = blk["init"]
        assert init == "none" or trans[init]["prior"] is False
        obj = blk["object"]
        n = len(obj["points"])
        for key in ("corner_ul", "corner_ur", "corner_bl", "corner_br"):
            assert 0 <= obj[key] < n
        if init != "none":   # visgeom starts board poses from these corners: they must be right
            assert init_corners(obj["points"], tuple(range(n))) == {k: obj[k] for k in
                                                                     ("corner_ul", "corner_ur", "corner_bl", "corner_br")}
        for entry in files[blk["data_file"]]:
            for ob in entry:
                assert len(ob["points"]) == n
                assert all(len(p) == 2 for p in ob["points"])


def test_job_and_export_follow_visgeoms_rules(tmp_path: Path) -> None:
    """No null anywhere, init only on transforms without a prior, every points list as long as its
    block's board, corners visgeom starts poses from at the board origin / +x / +y: for ``pixart job``
    of the samples, for its solved export, and for an older job with null points (a result solved
    from it exports the same way); pixart reads all of them back to the same observations."""
    from pixart_cli.job.stage import build
    from pixart_cli.models.rig import Rig
    from pixart_cli.models.sets import Sets

    rig = io.read_model(SAMPLES / "rig.json", Rig)
    sets = io.read_model(SAMPLES / "out" / "sets.json", Sets)
    job, files = build(rig, sets)
    _rules(job, files)
    n_obs = sum(len(f) for v in files.values() for f in v)
    assert n_obs == len(sets.observations)
    # an older job (null points, null sequence values): converted, nothing lost
    old = json.loads((DATA / "samples_job" / "job.json").read_text())
    tables = {n: json.loads((DATA / "samples_job" / n).read_text()) for n in {b["data_file"] for b in old["data"]}}
    merged: list[list[dict[str, Any]]] = [[] for _ in range(len(next(iter(tables.values()))))]   # back to one file with nulls
    for b in old["data"]:
        idx = [[round(c, 9) for c in p] for p in b["object"]["points"]]
        board = [[round(float(c), 9) for c in p] for p in rig.board.points_m]
        for f, entry in enumerate(tables[b["data_file"]]):
            for ob in entry:
                if ob["camera"] != b["camera"]:
                    continue
                pts: list[Any] = [None] * len(board)
                for k, p in enumerate(ob["points"]):
                    pts[board.index(idx[k])] = p
                merged[f].append({"camera": ob["camera"], "points": pts})
    old_job = json.loads(json.dumps(old))
    seen: set[str] = set()
    blocks = []
    for b in old_job["data"]:
        if b["camera"] not in seen:
            seen.add(b["camera"])
            b = dict(b, data_file="old.json", object=dict(b["object"], points=[list(p) for p in rig.board.points_m]))
            blocks.append(b)
    old_job["data"] = blocks
    old_job["transformations"][0].update(prior=True, value=[None] * len(merged))
    old_job["transformations"][0]["value"][5] = [0.4, 0.5, 0.45, 0.0, 0.0, 0.1]
    conv, conv_files = for_visgeom(old_job, {"old.json": merged}.__getitem__)
    _rules(conv, conv_files)
    seq = conv["transformations"][0]
    assert seq["unused"] == [k for k in range(len(merged)) if k != 5]
    assert sum(len(f) for v in conv_files.values() for f in v) == sum(len(f) for f in merged)
    # pixart reads its own output: the samples' job solves to the golden result's cost
    for name, content in files.items():
        io.write_json(tmp_path / name, content)
    res = run(job, tmp_path)
    golden = io.read_json(SAMPLES / "out" / "result.json")
    assert abs((res.convergence.final_cost or 0) / golden["convergence"]["final_cost"] - 1) < 1e-7
