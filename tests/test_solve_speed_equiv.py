"""The fast paths of the solve's parsing and result assembly (issue 13) give what the one-at-a-time
definitions give: the numpy check of an ir_data block's points the same arrays as the point-by-point
check and, on bad input, the same first error; the residual table from columns the rows and figures
of a per-row reference; the localisation map from stacked chain-rule Jacobians the sigmas of the
documented central-difference Jacobians (plane_jacobians, pair_jacobians, aligned_jacobians)."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from pixart_cli import cameras
from pixart_cli.errors import InvalidInput
from pixart_cli.models.result import Residual
from pixart_cli.solve import jobio
from pixart_cli.solve import result as rs
from pixart_cli.solver import locsigma as ls
from tests.conftest import run_cli
from tests.test_job_format import _good_job
from tests.test_locsigma import _cams

# ---------------------------------------------------------------- parsing: ir_data points


def _obs(rng: np.random.Generator, n_obs: int, n: int) -> list[tuple[int, int, dict[str, Any]]]:
    """Well-formed observations: ints and floats, null points, stderr absent / null / 0 / bool."""
    out = []
    for f in range(n_obs):
        pts: list[Any] = []
        for _ in range(n):
            r = rng.random()
            pts.append(None if r < 0.15 else [int(rng.integers(0, 1024)), float(rng.uniform(-5e5, 5e5))]
                       if r < 0.3 else rng.uniform(0, 1024, 2).tolist())
        ob: dict[str, Any] = {"camera": "c", "points": pts}
        r = rng.random()
        if r < 0.7:
            ob["stderr"] = [None if rng.random() < 0.1 else 0 if rng.random() < 0.1 else True
                            if rng.random() < 0.05 else float(rng.uniform(0, 2)) for _ in range(n)]
        elif r < 0.85:
            ob["stderr"] = None
        out.append((3 * f + 1, f % 3, ob))
    return out


@pytest.mark.parametrize("seed", range(4))
def test_numpy_point_check_equals_the_point_by_point_one(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 3 + seed % 3
    obs = _obs(rng, 60, n)
    fast = jobio._fast_points(obs, n)
    assert fast is not None
    slow = jobio._checked_points(obs, n, Path("d.json"))
    for a, b, dtype in zip(fast, slow, (int, int, float, float), strict=True):
        b = np.asarray(b, dtype=dtype)
        assert a.dtype == b.dtype and a.shape == np.asarray(b).reshape(a.shape).shape
        assert np.array_equal(a, b.reshape(a.shape), equal_nan=True)
    assert jobio._fast_points([], n) is not None and len(jobio._fast_points([], n)[0]) == 0


#: one bad entry each (observation 7 of 20, point 1 unless said): what the point-by-point check says.
BAD_POINTS = {
    "points not a list": (lambda ob: ob.update(points={"u": 1}), "[7][0].points: expected 4 points, got dict"),
    "too few points": (lambda ob: ob["points"].pop(), "[7][0].points: expected 4 points, got 3"),
    "stderr too short": (lambda ob: ob.update(stderr=[0.1]), "[7][0].stderr: expected 4 entries"),
    "stderr a number": (lambda ob: ob.update(stderr=0.1), "[7][0].stderr: expected 4 entries"),
    "point of 3": (lambda ob: ob["points"][1].append(1.0), "[7][0].points[1]: expected [u, v] or null"),
    "point of 1": (lambda ob: ob["points"][1].pop(), "[7][0].points[1]: expected [u, v] or null"),
    "point a number": (lambda ob: ob["points"].__setitem__(1, 5.0), "[7][0].points[1]: expected [u, v] or null"),
    "point a string": (lambda ob: ob["points"].__setitem__(1, "12"), "[7][0].points[1]: expected [u, v] or null"),
    "coordinate a string": (lambda ob: ob["points"][1].__setitem__(0, "1"),
                            "[7][0].points[1]: expected [u, v] or null"),
    "coordinate a bool": (lambda ob: ob["points"][1].__setitem__(1, True),
                          "[7][0].points[1]: expected [u, v] or null"),
    "coordinate null": (lambda ob: ob["points"][1].__setitem__(1, None),
                        "[7][0].points[1]: expected [u, v] or null"),
    "nested point": (lambda ob: ob["points"].__setitem__(1, [[1, 2], [3, 4]]),
                     "[7][0].points[1]: expected [u, v] or null"),
    "pixel too large": (lambda ob: ob["points"][1].__setitem__(0, 2e6),
                        "[7][0].points[1]: pixel [2000000.0, "),
    "stderr negative": (lambda ob: ob["stderr"].__setitem__(1, -0.1),
                        "[7][0].stderr[1]: expected a number > 0, or 0 or null (unknown)"),
    "stderr a string": (lambda ob: ob["stderr"].__setitem__(1, "0.1"),
                        "[7][0].stderr[1]: expected a number > 0, or 0 or null (unknown)"),
    "stderr too large": (lambda ob: ob["stderr"].__setitem__(1, 1e7),
                         "[7][0].stderr[1]: expected a number > 0, or 0 or null (unknown)"),
    "stderr a list": (lambda ob: ob["stderr"].__setitem__(1, [0.1]),
                      "[7][0].stderr[1]: expected a number > 0, or 0 or null (unknown)"),
}


@pytest.mark.parametrize("case", sorted(BAD_POINTS))
def test_bad_points_give_the_point_by_point_error(case: str) -> None:
    edit, text = BAD_POINTS[case]
    obs = [(f, 0, {"camera": "c", "points": [[10.0 + f, 20.0], [30, 40], [50.5, 60.5], [70.0, 80.0]],
                   "stderr": [0.1, 0.2, 0.3, 0.4]}) for f in range(20)]
    edit(obs[7][2])
    fast = jobio._fast_points(obs, 4)
    with pytest.raises(InvalidInput) as err:
        jobio._checked_points(obs, 4, Path("d.json"))
    assert fast is None
    assert str(err.value).startswith("d.json: " + text), str(err.value)


def test_stderr_of_a_null_point_is_not_checked() -> None:
    """As before: the stderr of an absent point is never read, whatever it holds."""
    obs = [(0, 0, {"camera": "c", "points": [None, [1.0, 2.0]], "stderr": ["x", 0.5]})]
    fast = jobio._fast_points(obs, 2)
    assert fast is not None and fast[3].tolist() == [0.5] and fast[1].tolist() == [1]
    assert jobio._checked_points(obs, 2, Path("d.json"))[3] == [0.5]


def test_a_job_with_two_bad_points_names_the_first(tmp_path: Path) -> None:
    """Through the command: exit 3, one line naming the data file and the first bad place in file
    order (frame 3 before frame 9), however the fast check failed."""
    job = _good_job(tmp_path)
    frames = json.loads((tmp_path / "d.json").read_text())
    frames[9][0]["points"][0] = "bad"
    frames[3][0]["points"][2] = [1.0, float("1e7")]
    (tmp_path / "d.json").write_text(json.dumps(frames))
    (tmp_path / "job.json").write_text(json.dumps(job))
    out = run_cli(["solve", tmp_path / "job.json", "-o", tmp_path / "r.json"], expect=3)
    lines = out.output.strip().splitlines()
    assert len(lines) == 1 and "d.json: [3][0].points[2]: pixel [1.0, 10000000.0] is not a finite" in lines[0], lines
    assert not (tmp_path / "r.json").exists()


def test_parse_of_a_good_job_equals_the_point_by_point_check(tmp_path: Path) -> None:
    """A whole parse (fast path) against the blocks the point-by-point check builds."""
    job = _good_job(tmp_path)
    frames = json.loads((tmp_path / "d.json").read_text())
    frames[0][0]["points"][2] = None
    frames[1][0]["stderr"] = [0.2, None, 0, 0.2, True, 0.2]
    (tmp_path / "d.json").write_text(json.dumps(frames))
    pj = jobio.parse(job, tmp_path)
    obs = [(f, 0, e[0]) for f, e in enumerate(frames)]
    fr, pt, uv, sg = jobio._checked_points(obs, 6, tmp_path / "d.json")
    b = pj.blocks[0]
    assert np.array_equal(b.frame, fr) and np.array_equal(b.point, pt) and np.array_equal(b.uv, np.asarray(uv))
    sga = np.asarray(sg)
    known = np.isfinite(sga)
    assert np.array_equal(b.sigma[known], sga[known])
    assert np.all(b.sigma[~known] == np.median(sga[known]))
    assert b.labels == [f"press {f}" for f in range(len(frames))]


# ---------------------------------------------------------------- result: the residual table


def _reference_table(pj: Any, sol: Any, mp: Any) -> tuple[list[dict[str, Any]], dict[int, dict[str, Any]]]:
    """The table row by row, as solve/result.py built it before (validated rows, Python floats)."""
    rows: list[dict[str, Any]] = []
    acc: dict[int, dict[str, Any]] = {}
    for bi, jb in enumerate(mp.block):
        blk = sol.problem.blocks[bi]
        cam = pj.blocks[jb].camera
        a = acc.setdefault(cam, {"d2": [], "frames": set(), "out": 0})
        for m in np.flatnonzero(sol.valid[bi]):
            r = Residual(press=int(blk.frame[m]), camera=pj.cams[cam].name, point=int(blk.point[m]),
                         u=float(blk.uv[m, 0]), v=float(blk.uv[m, 1]), du=float(sol.residuals[bi][m, 0]),
                         dv=float(sol.residuals[bi][m, 1]), outlier=bool(sol.outlier[bi][m]))
            rows.append(r.model_dump(mode="json"))
            if r.outlier:
                a["out"] += 1
            else:
                a["d2"].append(r.du ** 2 + r.dv ** 2)
                a["frames"].add(r.press)
    per = {k: {"rms": float(np.sqrt(np.mean(v["d2"]))) if v["d2"] else None, "obs": len(v["frames"]),
               "pts": len(v["d2"]), "out": v["out"]} for k, v in acc.items()}
    return rows, per


def test_residual_table_from_columns_equals_the_row_by_row_one() -> None:
    rng = np.random.default_rng(5)
    cams = [SimpleNamespace(name=f"cam{i}") for i in range(3)]
    jblocks = [SimpleNamespace(camera=c) for c in (0, 1, 0, 2, 1)]
    blocks, res, valid, outl = [], [], [], []
    for k in range(5):
        M = [0, 40, 25, 60, 33][k]
        blocks.append(SimpleNamespace(frame=np.sort(rng.integers(0, 30, M)), point=rng.integers(0, 4, M),
                                      uv=rng.uniform(0, 1024, (M, 2))))
        res.append(rng.normal(0, 0.3, (M, 2)))
        valid.append(rng.random(M) > 0.1)
        outl.append(rng.random(M) < 0.1 if k != 3 else np.ones(M, bool))   # cam2: all outliers
    pj = SimpleNamespace(cams=cams, blocks=jblocks)
    mp = SimpleNamespace(block=[4, 0, 2, 3, 1])   # solver blocks in another order than the job's
    sol = SimpleNamespace(problem=SimpleNamespace(blocks=[blocks[i] for i in mp.block]),
                          residuals=[res[i] for i in mp.block], valid=[valid[i] for i in mp.block],
                          outlier=[outl[i] for i in mp.block])
    rows, per, d2, out = rs._residual_table(pj, sol, mp)   # type: ignore[arg-type]
    ref_rows, ref_per = _reference_table(pj, sol, mp)
    assert [r.model_dump(mode="json") for r in rows] == ref_rows
    assert per == ref_per and per[2]["rms"] is None and per[2]["out"] > 0
    assert np.array_equal(d2, [r["du"] ** 2 + r["dv"] ** 2 for r in ref_rows])
    assert np.array_equal(out, [r["outlier"] for r in ref_rows])


def test_fast_residual_rows_are_model_construct_rows() -> None:
    assert rs._rows_like_construct()   # this pydantic: the fast path is the one in use
    cols: tuple[list[Any], ...] = ([3, 4], ["a", "b"], [0, 2], [1.5, 2.5], [3.5, 4.5], [0.1, -0.2],
                                   [0.3, 0.0], [False, True])
    fast = rs._residual_rows(*cols, fast=True)
    slow = rs._residual_rows(*cols, fast=False)
    for a, b in zip(fast, slow, strict=True):
        assert type(a) is Residual and a == b and a.model_fields_set == b.model_fields_set
        assert a.model_dump_json() == b.model_dump_json()
        assert a.model_copy(update={"du": 9.0}).du == 9.0 and a.du != 9.0


# ---------------------------------------------------------------- result: the localisation map


def _reference_maps(cams: list[ls.LocCamera], C: np.ndarray, h: float, step: float, noise: float,
                    align: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(calib singles, total singles, calib pair) from the documented per-camera and per-pair
    central-difference Jacobians, embedded in the joint layout (no shortcut)."""
    grid = ls.floor_grid(cams, h, step)
    off = ls.offsets(cams)
    n = off[-1] + cams[-1].n
    cal, tot = np.full((len(cams), len(grid)), np.nan), np.full((len(cams), len(grid)), np.nan)
    if align:
        parts, M, centre = ls.aligned_jacobians(cams, grid, h)
    else:
        parts = []
        for i, c in enumerate(cams):
            uv, ok = ls.project(c, grid)
            J = np.zeros((int(ok.sum()), 2, n))
            Jc, Ju = ls.plane_jacobians(c, uv[ok], h)
            J[:, :, off[i]:off[i] + c.n] = Jc
            parts.append((ok, J, Ju))
    for i, (ok, J, Ju) in enumerate(parts):
        cal[i, ok] = ls.sigma_mm(J, C)
        tot[i, ok] = ls.sigma_mm(J, C, Ju, noise)
    pair = np.full(len(grid), np.nan)
    for i, a in enumerate(cams):
        for j in range(i + 1, len(cams)):
            b = cams[j]
            ok = parts[i][0] & parts[j][0]
            if not ok.any():
                continue
            Jab, _ = ls.pair_jacobians(a, b, ls.project(a, grid[ok])[0], ls.project(b, grid[ok])[0])
            J = np.zeros((int(ok.sum()), 2, n))
            J[:, :, off[i]:off[i] + a.n] = Jab[:, :, :a.n]
            J[:, :, off[j]:off[j] + b.n] = Jab[:, :, a.n:]
            if align:
                J = ls.align_point_jacobian(J, grid[ok, :2], M, centre)
            pair[ok] = np.fmin(pair[ok], ls.sigma_mm(J, C))
    return cal, tot, pair


def _mixed_rig() -> list[ls.LocCamera]:
    """The sample's cameras, each as another registry model (its own parameter count)."""
    out = []
    for c, model in zip(_cams(), ("pinhole", "radtan", "kb", "ds", "eucm", "ucm"), strict=False):
        vals = np.asarray(cameras.get(model).from_pinhole(380.0, 375.0, 512.0, 384.0), dtype=float)
        if model == "radtan":
            vals[4:6] = [-0.05, 0.01]
        if model == "kb":
            vals[4] = 0.02
        out.append(ls.LocCamera(c.name, model, vals, c.T, c.width, c.height))
    return out


@pytest.mark.parametrize("rig", ["sample", "mixed"])
@pytest.mark.parametrize("align", [True, False])
def test_localisation_map_equals_the_central_difference_definition(rig: str, align: bool) -> None:
    cams = _cams() if rig == "sample" else _mixed_rig()
    off = ls.offsets(cams)
    n = off[-1] + cams[-1].n
    rng = np.random.default_rng(2)
    A = rng.normal(size=(n, n)) * 1e-3
    C = A @ A.T + 1e-8 * np.eye(n)
    cal, tot = ls.height_map_pair(cams, C, 0.45, 0.1, 0.2, align=align)
    rcal, rtot, rpair = _reference_maps(cams, C, 0.45, 0.1, 0.2, align)
    assert np.isfinite(cal.pair).sum() > 50 and np.isfinite(cal.single).sum() > 200
    # The chain rule and the central differences of the composite differ by the differences' own
    # truncation error: ~1e-8 relative on the sample's EUCM cameras; on radtan's k3 at the image
    # corners, where the distortion bends fast, ~1e-6 (there steps of 1e-5 and 1e-4 disagree by 6e-4,
    # so neither is better than ~1e-5). The figures are written to 1e-4 mm (1e-4 of a ~1 mm sigma).
    rtol = 1e-7 if rig == "sample" else 2e-5
    for got, want in ((cal.single, rcal), (tot.single, rtot), (cal.pair, rpair)):
        assert np.array_equal(np.isnan(got), np.isnan(want))
        m = np.isfinite(want)
        assert np.allclose(got[m], want[m], rtol=rtol, atol=0.0)
    assert np.isnan(tot.pair).all()


def test_partials_of_the_ray_geometry_are_exact() -> None:
    """The closed-form derivatives of the plane hit and of the closest point of two rays against
    central differences of _plane and _closest (their own, at 1e-6)."""
    rng = np.random.default_rng(9)
    c1, c2 = np.array([0.2, -0.1, 2.6]), np.array([1.1, 0.3, 2.5])
    d1 = rng.normal([0, 0, -1], 0.3, (40, 3))
    d2 = rng.normal([0, 0, -1], 0.3, (40, 3))
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    d2 /= np.linalg.norm(d2, axis=1, keepdims=True)
    X_d1, X_c1, X_d2, X_c2 = ls._closest_partials(c1, d1, c2, d2)
    P_d, P_c = ls._plane_partials(c1, d1, 0.45)
    e = 1e-6
    for j in range(3):
        u = np.zeros(3)
        u[j] = e
        fd = [(ls._closest(c1, d1 + u, c2, d2) - ls._closest(c1, d1 - u, c2, d2)) / (2 * e),
              (ls._closest(c1 + u, d1, c2, d2) - ls._closest(c1 - u, d1, c2, d2)) / (2 * e),
              (ls._closest(c1, d1, c2, d2 + u) - ls._closest(c1, d1, c2, d2 - u)) / (2 * e),
              (ls._closest(c1, d1, c2 + u, d2) - ls._closest(c1, d1, c2 - u, d2)) / (2 * e),
              (ls._plane(c1, d1 + u, 0.45) - ls._plane(c1, d1 - u, 0.45)) / (2 * e),
              (ls._plane(c1 + u, d1, 0.45) - ls._plane(c1 - u, d1, 0.45)) / (2 * e)]
        for X, f in zip((X_d1, X_c1, X_d2, X_c2, P_d, P_c), fd, strict=True):
            assert np.allclose(X[:, :, j], f, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("model", sorted(cameras.MODELS))
def test_ray_derivatives_are_those_of_the_unprojection(model: str) -> None:
    """The ray bank's derivatives of the unit rays (implicit function of the projection) against
    Richardson-extrapolated central differences of the model's own unprojection (error O(e^4)):
    to 1e-6 of the largest, for every registry model, with distortion where the model has it."""
    base = _cams()[0]
    vals = np.asarray(cameras.get(model).from_pinhole(380.0, 375.0, 512.0, 384.0), dtype=float)
    names = cameras.info(model).params
    for i, name in enumerate(names):   # some distortion, so its columns are not trivial
        if name in ("k1", "k2", "p1", "p2"):
            vals[i] = {"k1": -0.05, "k2": 0.01, "p1": 1e-3, "p2": -1e-3}[name]
    cam = ls.LocCamera(base.name, model, vals, base.T, base.width, base.height)
    grid = ls.floor_grid([cam], 0.45, 0.1)
    bank = ls._ray_bank(cam, grid)
    assert len(bank.uv) > 100
    m = cameras.get(model)
    R = cam.T[:3, :3]

    def ray(v: np.ndarray, uv: np.ndarray) -> np.ndarray:
        return m.unproject(v, uv)[0] @ R.T

    P = len(vals)
    for k in range(P + 2):
        fd = []
        for e in (2e-5, 1e-5):
            if k < P:
                e *= max(abs(vals[k]), 1.0)
                vp, vm = vals.copy(), vals.copy()
                vp[k] += e
                vm[k] -= e
                fd.append((ray(vp, bank.uv) - ray(vm, bank.uv)) / (2 * e))
            else:
                du = np.zeros(2)
                du[k - P] = 1e-2 * e / 1e-5
                fd.append((ray(vals, bank.uv + du) - ray(vals, bank.uv - du)) / (2 * du[k - P]))
        rich = (4 * fd[1] - fd[0]) / 3
        got = bank.dd[:, :, k] if k < P else bank.dd[:, :, cam.n + k - P]
        scale = np.abs(rich).max()
        if scale == 0:   # a parameter without effect here (as pinhole's none)
            assert np.abs(got).max() < 1e-12
            continue
        assert np.abs(got - rich).max() <= 1e-6 * scale, (names[k] if k < P else "uv"[k - P])


@pytest.mark.parametrize(("entry", "text"), [
    (0, "[5]: expected a list of {camera, points}"),
    ({}, "[5]: expected a list of {camera, points}"),
    ([{"camera": "c"}], "[5][0]: expected {camera, points: [[u, v] | null, ...]}"),
    ([{"camera": True, "points": []}], "[5][0].camera: expected a camera name or index"),
    ([{"camera": 3, "points": []}], "[5][0].camera: camera index 3 out of range"),
])
def test_data_file_structure_errors_after_empty_frames(tmp_path: Path, entry: Any, text: str) -> None:
    """Frames no camera saw (empty lists) are skipped by the structural pass, not the check of
    the others: the first bad entry is still named, before any later one."""
    data: list[Any] = [[] for _ in range(12)]
    data[2] = [{"camera": "c", "points": [[1.0, 2.0]]}]
    data[5] = entry
    data[9] = 7   # a later bad entry: not the one named
    (tmp_path / "d.json").write_text(json.dumps(data))
    cams = [SimpleNamespace(name="c")]
    with pytest.raises(InvalidInput) as err:
        jobio._data_file(tmp_path / "d.json", cams, {})   # type: ignore[arg-type]
    assert str(err.value) == f"{tmp_path / 'd.json'}: {text}"
    data[5], data[9] = [], []
    (tmp_path / "e.json").write_text(json.dumps(data))
    _, by_cam = jobio._data_file(tmp_path / "e.json", cams, {})   # type: ignore[arg-type]
    assert [(f, j) for f, j, _ in by_cam["c"]] == [(2, 0)]
