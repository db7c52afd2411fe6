"""The result assembly's fast paths (issue 13) write the result.json their reference paths write:
the solved job copied by an orjson round trip instead of ``copy.deepcopy``, and the ray centre's
columns of the localisation Jacobians added in place instead of a product with the bank's ``dc``.
Byte for byte on whole jobs (the sample: partial views and camera pose priors; a simulated lab
rig; a one-camera chain of constant transforms), and on the pieces themselves."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pixart_cli import io
from pixart_cli.solve import result as rs
from pixart_cli.solve import stage
from pixart_cli.solve.jobio import parse
from pixart_cli.solver import locsigma as ls
from tests.conftest import run_cli
from tests.test_job_format import _good_job
from tests.test_solve_synthetic import lab_rig, make_sets, true_poses

ROOT = Path(__file__).resolve().parent.parent


def _reference_add_centre(J: np.ndarray, G: np.ndarray, X_c: np.ndarray, K: int, at: int = 0) -> None:
    """The product the fast path replaces: ``G[:, :, :K] + X_c @ dc`` with the bank's ``dc``."""
    dc = np.zeros((3, K))
    dc[:, K - 6:K - 3] = np.eye(3)
    J[:, :, at:at + K] = G[:, :, :K] + X_c @ dc


def _assemble_args(job_path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[tuple[Any, ...], dict[str, Any]]:
    """The arguments stage.run gives result assembly on one solve of ``job_path`` (a copy)."""
    seen: dict[str, Any] = {}
    real = stage.assemble

    def keep(*a: Any, **k: Any) -> Any:
        seen["args"] = copy.deepcopy((a, k))
        return real(*a, **k)

    monkeypatch.setattr(stage, "assemble", keep)
    stage.run(io.read_json(job_path), job_path.parent)
    monkeypatch.setattr(stage, "assemble", real)
    return seen["args"]


def _assembled(job_path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[bytes, bytes, dict[str, int]]:
    """result.json bytes of one solve assembled by the fast paths and by the reference paths (the
    same solution), and how often each reference ran."""
    args = _assemble_args(job_path, monkeypatch)
    a, k = copy.deepcopy(args)
    fast = io.dump_json(rs.assemble(*a, **k))
    calls = {"copy": 0, "centre": 0}

    def slow_copy(raw: Any) -> Any:
        calls["copy"] += 1
        return copy.deepcopy(raw)

    def slow_centre(*args: Any) -> None:
        calls["centre"] += 1
        _reference_add_centre(*args)

    monkeypatch.setattr(rs, "_json_copy", slow_copy)
    monkeypatch.setattr(ls, "_add_centre", slow_centre)
    a, k = copy.deepcopy(args)
    slow = io.dump_json(rs.assemble(*a, **k))
    return fast, slow, calls


def _lab_job(tmp: Path) -> Path:
    rig = lab_rig()
    sets, _ = make_sets(rig, true_poses(rig, 5), presses=40, seed=5)
    io.write_model(tmp / "rig.json", rig)
    io.write_model(tmp / "sets.json", sets)
    run_cli(["job", "--rig", tmp / "rig.json", tmp / "sets.json", "-o", tmp / "job.json"])
    return tmp / "job.json"


def _chain_job(tmp: Path) -> Path:
    (tmp / "job.json").write_text(json.dumps(_good_job(tmp)))
    return tmp / "job.json"


@pytest.mark.parametrize("which", ["sample", "lab", "chain"])
def test_result_of_the_fast_paths_is_the_reference_one_byte_for_byte(
        which: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = {"sample": lambda: ROOT / "samples" / "out" / "job.json", "lab": lambda: _lab_job(tmp_path),
            "chain": lambda: _chain_job(tmp_path)}[which]()
    pj = parse(io.read_json(path), path.parent)
    if which == "sample":   # what the sample stands for here: partial views and pose priors
        assert any(np.any(np.unique(b.frame, return_counts=True)[1] < b.n_board_points) for b in pj.blocks)
        assert any(p.prior_T is not None for p in pj.poses.values())
    fast, slow, calls = _assembled(path, monkeypatch)
    assert calls["copy"] == 1
    res = json.loads(fast)
    if res["extra"].get("localisation") is not None:   # the map was built, through the reference
        loc = res["extra"]["localisation"]
        pairs = any(h["calib_pair"]["n"] for h in loc["heights"])
        assert calls["centre"] >= len(loc["cameras"]) + 2 * pairs   # one per camera, two per pair
        assert pairs or which == "chain"
    assert fast == slow
    assert res["job"] != io.read_json(path)   # the solved values went into the copy, not the parse's job
    assert json.dumps(pj.raw) == json.dumps(io.read_json(path))


@pytest.mark.parametrize("K", [10, 12, 15])
@pytest.mark.parametrize("at", [0, 7])
def test_centre_columns_added_in_place_equal_the_product(K: int, at: int) -> None:
    rng = np.random.default_rng(K + at)
    N = 57
    G = rng.normal(size=(N, 2, K + 2)) * 10.0 ** rng.integers(-8, 8, (N, 2, K + 2))
    X_c = rng.normal(size=(N, 2, 3))
    X_c[3] = 0.0
    got, want = np.full((N, 2, at + K + 3), 7.0), np.full((N, 2, at + K + 3), 7.0)
    ls._add_centre(got, G, X_c, K, at)
    _reference_add_centre(want, G, X_c, K, at)
    assert np.array_equal(got, want)
    assert np.all(got[:, :, :at] == 7.0) and np.all(got[:, :, at + K:] == 7.0)   # nothing else written


def test_centre_columns_are_those_of_a_ray_bank() -> None:
    """The fast path's column rule (dt at K-6..K-3) is the bank's dc, for every registry model."""
    from pixart_cli import cameras
    from tests.test_locsigma import _cams

    base = _cams()[0]
    for model in sorted(cameras.MODELS):
        vals = np.asarray(cameras.get(model).from_pinhole(380.0, 375.0, 512.0, 384.0), dtype=float)
        cam = ls.LocCamera(base.name, model, vals, base.T, base.width, base.height)
        bank = ls._ray_bank(cam, ls.floor_grid([cam], 0.45, 0.2))
        want = np.zeros((3, bank.K))
        want[:, bank.K - 6:bank.K - 3] = np.eye(3)
        assert np.array_equal(bank.dc, want), model


def test_json_copy_is_a_deep_copy_or_falls_back() -> None:
    raw = {"a": [1, 2.5, -0.0, 1e308, None, True, "s", {"b": [[1.0, 2], []]}], "c": {}}
    out = rs._json_copy(raw)
    assert out == raw and json.dumps(out) == json.dumps(raw)
    out["a"][7]["b"][0].append(3.0)
    out["c"]["x"] = 1
    assert raw["a"][7]["b"][0] == [1.0, 2] and raw["c"] == {}
    for odd in ({"t": (1, 2)}, {"n": math.nan}, {1: "k"}, {"big": 2 ** 70}, {"s": {1, 2}},
                {"f": np.float32(0.1)}):
        got = rs._json_copy(odd)
        assert repr(got) == repr(copy.deepcopy(odd)) and got is not odd


@pytest.mark.parametrize("aligned", [True, False])
def test_variance_as_one_quadratic_form_equals_its_three_terms(aligned: bool) -> None:
    """The localisation variance as one quadratic form of [J, B] against the three terms of its
    definition summed apart (J C J^T - 2 J C M^T B^T + B M C M^T B^T): a reordering of sums, to
    1e-12 relative, also where the alignment removes most of the variance."""
    rng = np.random.default_rng(3 + aligned)
    n, k, N = 40, 12, 300
    A = rng.normal(size=(n, n)) * 1e-3
    C = A @ A.T + 1e-9 * np.eye(n)
    idx = np.r_[4:10, 20:26]
    Jc = rng.normal(size=(N, 2, k))
    xy = rng.uniform(-2.0, 2.0, (N, 2))
    al = None
    if aligned:   # J is mostly the rigid motion the alignment removes: the terms cancel ~100x
        centre = np.array([0.1, -0.2])
        M = np.zeros((3, n))
        M[:, idx] = rng.normal(size=(3, k))
        Jc = (ls._rigid2(xy, centre) @ M[:, idx]) + 0.1 * Jc
        al = ls._Align(M, centre, C @ M.T, M @ C @ M.T)
    got = ls._variance(Jc, idx, C, xy if aligned else None, al)
    want = ls._variance_terms(Jc, idx, C, xy if aligned else None, al)
    assert np.all(want > 0)
    if aligned:
        assert np.median(want / ls._variance(Jc, idx, C)) < 0.05
    assert np.allclose(got, want, rtol=1e-12, atol=0.0)
    J = np.zeros((N, 2, n))   # and both are the definition, J formed in the joint layout
    J[:, :, idx] = Jc
    if al is not None:
        J = ls.align_point_jacobian(J, xy, al.M, al.centre)
    assert np.allclose(got, np.einsum("nak,kl,nal->n", J, C, J), rtol=1e-9, atol=0.0)


def _closest_partials_terms(c1: np.ndarray, d1: np.ndarray, c2: np.ndarray, d2: np.ndarray
                            ) -> tuple[np.ndarray, ...]:
    """The closest point's partials term by term (the broadcast sums the two products replace)."""
    w = c1 - c2
    b = np.einsum("ij,ij->i", d1, d2)
    dd, e = d1 @ w, d2 @ w
    q = 1.0 - b * b
    den = np.maximum(q, 1e-12)
    s, t = (b * e - dd) / den, (e - b * dd) / den
    gden = np.where(q > 1e-12, -2.0 * b, 0.0)
    s_b, s_e, s_dd = ((e - s * gden) / den)[:, None], (b / den)[:, None], (-1.0 / den)[:, None]
    t_b, t_e, t_dd = ((-dd - t * gden) / den)[:, None], (1.0 / den)[:, None], (-b / den)[:, None]
    ds_d1, dt_d1 = s_b * d2 + s_dd * w, t_b * d2 + t_dd * w
    ds_d2, dt_d2 = s_b * d1 + s_e * w, t_b * d1 + t_e * w
    ds_c1, dt_c1 = s_dd * d1 + s_e * d2, t_dd * d1 + t_e * d2
    a1, a2 = 0.5 * d1[:, :2, None], 0.5 * d2[:, :2, None]
    eye = np.eye(3)[:2]
    X_d1 = a1 * ds_d1[:, None] + a2 * dt_d1[:, None] + 0.5 * s[:, None, None] * eye
    X_d2 = a1 * ds_d2[:, None] + a2 * dt_d2[:, None] + 0.5 * t[:, None, None] * eye
    X_c1 = a1 * ds_c1[:, None] + a2 * dt_c1[:, None]
    return X_d1, X_c1 + 0.5 * eye, X_d2, 0.5 * eye - X_c1


def test_closest_point_partials_by_products_equal_the_term_by_term_ones() -> None:
    """Rays of a ceiling pair: to 1e-13 of each point's largest partial. Nearly parallel rays (the
    denominator clamped at 1e-12) among them: there the terms reach ~1e11 and cancel to ~1e3, so
    both sums carry ~1e-4 of rounding (a ray pair no camera pair of a rig has: 25 degrees apart for
    two ceiling cameras 1 m apart); they agree to that."""
    rng = np.random.default_rng(11)
    N = 400
    d1 = rng.normal([0, 0, -1], 0.3, (N, 3))
    d2 = rng.normal([0, 0, -1], 0.3, (N, 3))
    d2[:40] = d1[:40] + rng.normal(0, 1e-9, (40, 3))   # nearly parallel: den clamped at 1e-12
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    d2 /= np.linalg.norm(d2, axis=1, keepdims=True)
    c1, c2 = np.array([0.2, -0.1, 2.6]), np.array([1.1, 0.3, 2.5])
    for got, want in zip(ls._closest_partials(c1, d1, c2, d2), _closest_partials_terms(c1, d1, c2, d2),
                         strict=True):
        assert got.shape == want.shape == (N, 2, 3) and got.flags["C_CONTIGUOUS"]
        scale = np.abs(want).max(axis=(1, 2), keepdims=True)
        assert np.all(np.abs(got - want)[40:] <= 1e-13 * scale[40:])
        assert np.all(np.abs(got - want)[:40] <= 1e-6 * scale[:40])


@pytest.mark.parametrize("model", ["eucm", "radtan", "kb"])
def test_ray_bank_pseudo_inverse_is_numpys(model: str) -> None:
    """The bank's ray derivatives R pinv(J_X) (-J_theta) and R pinv(J_X), pinv written out,
    against numpy's SVD pseudo-inverse of the model's own projection Jacobian at the rays."""
    from pixart_cli import cameras
    from tests.test_locsigma import _cams

    base = _cams()[1]
    vals = np.asarray(cameras.get(model).from_pinhole(380.0, 375.0, 512.0, 384.0), dtype=float)
    cam = ls.LocCamera(base.name, model, vals, base.T, base.width, base.height)
    bank = ls._ray_bank(cam, ls.floor_grid([cam], 0.45, 0.1))
    m = cameras.get(model)
    d_cam = m.unproject(vals, bank.uv)[0]
    _, _, JX, Jp = m.project_jacobian(vals, d_cam)
    Rp = cam.T[:3, :3] @ np.linalg.pinv(JX)
    P = len(vals)
    for got, want in ((bank.dd[:, :, :P], -(Rp @ Jp)), (bank.dd[:, :, cam.n:], Rp)):
        scale = np.abs(want).max()
        assert scale > 0 and np.abs(got - want).max() <= 1e-10 * scale


@pytest.fixture(scope="module")
def sample_result() -> Any:
    """The sample's Result as the solve stage returns it (residual rows by the fast path)."""
    path = ROOT / "samples" / "out" / "job.json"
    return stage.run(io.read_json(path), path.parent)


def test_result_json_is_the_model_dump_and_its_bytes(sample_result: Any) -> None:
    from pixart_cli.models.result import result_json

    ref = sample_result.model_dump(mode="json")
    got = result_json(sample_result)
    assert list(got) == list(ref) and got == ref
    assert io.dump_json(got) == io.dump_json(sample_result)
    lean = sample_result.model_copy(update={"residuals": None})
    assert io.dump_json(result_json(lean)) == io.dump_json(lean)


def test_residual_rows_json_takes_plain_rows_as_they_are_and_others_through_pydantic(
        sample_result: Any) -> None:
    from pixart_cli.models.result import Residual, rows_json

    rows = sample_result.residuals
    assert len(rows) > 100
    plain = rows_json(rows)
    assert plain == [r.model_dump(mode="json") for r in rows]
    assert all(list(p) == list(Residual.model_fields) for p in plain[:10])
    validated = [Residual.model_validate(r.model_dump()) for r in rows[:5]]
    assert rows_json(validated) == [r.model_dump(mode="json") for r in validated]

    class Tagged(Residual):   # a row of another model: its own dump (with its extra field)
        tag: str = "x"

    mixed = [*rows[:3], Tagged(**rows[3].model_dump())]
    out = rows_json(mixed)
    assert out == [r.model_dump(mode="json") for r in mixed] and out[-1]["tag"] == "x"


def test_board_poses_json_are_their_model_dumps(sample_result: Any) -> None:
    from pixart_cli.models.result import BoardPose, rows_json

    poses = sample_result.board_poses
    assert len(poses) > 10
    assert rows_json(poses, BoardPose) == [p.model_dump(mode="json") for p in poses]
    with_session = [p.model_copy(update={"session": "night 1"}) for p in poses[:3]]
    assert rows_json(with_session, BoardPose) == [p.model_dump(mode="json") for p in with_session]


def test_residuals_sidecar_is_the_rows_dump(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Many rows go beside the result: the sidecar holds each row's model dump, byte for byte,
    and the result without them is what the model dumps."""
    from pixart_cli.commands import solve as solve_cmd
    from pixart_cli.models.result import Residual, Result

    monkeypatch.setattr(solve_cmd, "INLINE_RESIDUALS", 10)
    job = ROOT / "samples" / "out" / "job.json"
    res = _solve_cli(job, tmp_path / "r.json")
    side = (tmp_path / "r_residuals.json").read_bytes()
    rows = [Residual.model_validate(r) for r in json.loads(side)]
    assert side == io.dump_json([r.model_dump(mode="json") for r in rows])
    written = (tmp_path / "r.json").read_bytes()
    assert written == io.dump_json(Result.model_validate_json(written)) and res["residuals"] is None


def _solve_cli(job: Path, out: Path) -> dict[str, Any]:
    """``pixart solve JOB -o OUT`` in-process; the result written."""
    from click.testing import CliRunner

    from pixart_cli.cli import cli

    got = CliRunner().invoke(cli, ["solve", str(job), "-o", str(out), "-q"], catch_exceptions=False)
    assert got.exit_code in (0, 4), got.output   # written when a gate rejects it too
    return json.loads(out.read_bytes())


def test_not_json_text_at_finds_what_the_search_finds() -> None:
    """The one-pass check for control bytes answers as the regular expression does, on bytes,
    bytearrays and memoryviews, with and without such a byte."""
    from pixart_cli.formats import source

    assert source._NOT_JSON_BYTES == bytes(b for b in range(256) if source._NOT_JSON_TEXT.match(bytes([b])))
    rng = np.random.default_rng(3)
    for _ in range(500):
        n = int(rng.integers(0, 40))
        pool = np.array([*range(256), 9, 10, 13, *[65] * 200])
        data = bytes(rng.choice(pool, n).astype(np.uint8).tolist())
        m = source._NOT_JSON_TEXT.search(data)
        for x in (data, bytearray(data), memoryview(data)):
            assert source.not_json_text_at(x) == (m.start() if m else None)


def _reference_walk(path: Path, data: Any, cams: list[Any]) -> dict[str, list[tuple[int, int, Any]]]:
    """The data file walk the fast one replaces: every entry through the checked path
    (jobio._entry_camera, whose messages tests/test_job_format.py holds to)."""
    from pixart_cli.errors import InvalidInput
    from pixart_cli.solve import jobio

    by_cam: dict[str, list[tuple[int, int, Any]]] = {}
    for f, entry in enumerate(data):
        if not isinstance(entry, list):
            raise InvalidInput(f"{path}: [{f}]: expected a list of {{camera, points}}")
        for j, ob in enumerate(entry):
            by_cam.setdefault(jobio._entry_camera(ob, cams, f"{path}: [{f}][{j}]"), []).append((f, j, ob))
    return by_cam

class _Dict(dict):   # type: ignore[type-arg]
    """An entry that is a dict but not a plain one (taken by the checked path)."""


@pytest.mark.parametrize(("bad", "error"), [
    (None, True), ("x", True), (3, True), ([], True), ({"points": []}, True), ({"camera": "c1"}, True),
    ({"camera": None, "points": []}, True), ({"camera": True, "points": []}, True),
    ({"camera": 2.0, "points": []}, True), ({"camera": 7, "points": []}, True),
    ({"camera": -1, "points": []}, True), ({"camera": 1, "points": []}, False),
    (_Dict(camera="c0", points=[]), False), (_Dict(camera=5, points=[]), True), ("entry", True)])
def test_data_file_walk_gives_the_checked_walks_cameras_and_errors(
        bad: Any, error: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The data file walk takes plain entries at once and checks every other one as before: the
    same entries by camera (file order, camera indices named) and the same one-line error."""
    from pixart_cli.errors import InvalidInput
    from pixart_cli.solve import jobio
    from pixart_cli.solve.specs import CamSpec

    cams = [CamSpec(f"c{k}", "pinhole", np.zeros(4), np.zeros(4, bool), None) for k in range(3)]
    ok = {"camera": "c2", "points": [[1.0, 2.0]]}
    data: list[Any] = [[], [ok, {"camera": 0, "points": [None]}], [{"camera": "zz", "points": []}], [ok, ok]]
    data = [*data, "entry"] if bad == "entry" else [*data[:2], [ok, bad], *data[2:]]
    path = tmp_path / "d.json"
    monkeypatch.setattr(jobio.io, "read_json", lambda p: data)   # as parsed (a dict subclass too)
    want: Any
    try:
        want = _reference_walk(path, data, cams)
    except InvalidInput as exc:
        want = str(exc)
    try:
        got: Any = jobio._data_file(path, cams, {})[1]
    except InvalidInput as exc:
        got = str(exc)
    assert got == want
    assert isinstance(want, str) == error


def _reference_merge(blocks: list[Any]) -> list[Any]:
    """merge_split_blocks's rule written with Python sets and tuples: a camera's split blocks (one
    ir_data file each, the same chain and sequence) become one, their rows in (frame, point)
    order, unless a (frame, point) comes twice or a board index has two positions."""
    by_key: dict[tuple[Any, ...], list[int]] = {}
    for i, b in enumerate(blocks):
        if b.labels and b.labels[0].startswith("press ") and len(b.files) == 1:
            by_key.setdefault((b.camera, tuple(b.chain), b.seq), []).append(i)
    drop: set[int] = set()
    for members in (m for m in by_key.values() if len(m) > 1):
        bs = [blocks[i] for i in members]
        rows = [(int(f), int(p), x, u, sg) for b in bs
                for f, p, x, u, sg in zip(b.frame, b.point, b.X, b.uv, b.sigma, strict=True)]
        where: dict[int, np.ndarray] = {}
        one_place = all(np.all(np.abs(where.setdefault(p, x) - x) <= 1e-8 + 1e-5 * np.abs(x))
                        for _, p, x, _, _ in rows)
        if not one_place or len({(f, p) for f, p, *_ in rows}) < len(rows):
            continue
        rows.sort(key=lambda r: (r[0], r[1]))
        first = bs[0]
        first.frame = np.array([r[0] for r in rows], dtype=first.frame.dtype)
        first.point = np.array([r[1] for r in rows], dtype=first.point.dtype)
        first.X, first.uv = np.array([r[2] for r in rows]).reshape(-1, 3), np.array([r[3] for r in rows]).reshape(-1, 2)
        first.sigma = np.array([r[4] for r in rows], dtype=float)
        first.n_board_points = max(b.n_board_points for b in bs)
        first.labels = max((b.labels for b in bs), key=len)
        first.files = [f for b in bs for f in b.files]
        drop.update(members[1:])
    return [b for i, b in enumerate(blocks) if i not in drop]

def test_merge_split_blocks_merges_as_the_combined_key_does() -> None:
    """Split blocks of one camera merged, or left apart when a (frame, point) comes twice or a
    board index has two positions, as the rule written plainly (_reference_merge) decides."""
    from pixart_cli.solve.jobio import merge_split_blocks
    from pixart_cli.solve.specs import BlockSpec

    rng = np.random.default_rng(11)
    board = rng.normal(size=(5, 3))
    merged_some = apart_some = False
    for trial in range(60):
        blocks: list[BlockSpec] = []
        for cam in range(3):
            for part in range(int(rng.integers(1, 4))):
                n = int(rng.integers(0, 12))
                fr = np.sort(rng.choice(40, n, replace=False)) if trial % 3 else rng.integers(0, 6, n)
                pt = rng.integers(0, 5, n)
                X = board[pt] + (1e-3 if trial % 7 == 0 and part else 0.0)
                blocks.append(BlockSpec(len(blocks), cam, [("T", False, True)], "S", fr, pt, X,
                                        rng.normal(size=(n, 2)), rng.random(n), 5,
                                        [f"press {k}" for k in range(40)], [f"d{part}.json"]))
        ref = _reference_merge(copy.deepcopy(blocks))
        got = merge_split_blocks(copy.deepcopy(blocks))
        assert [b.index for b in got] == [b.index for b in ref]
        for a, b in zip(got, ref, strict=True):
            for name in ("frame", "point", "X", "uv", "sigma"):
                x, y = getattr(a, name), getattr(b, name)
                assert x.dtype == y.dtype and np.array_equal(x, y)
            assert (a.files, a.labels, a.n_board_points) == (b.files, b.labels, b.n_board_points)
        merged_some |= len(got) < len(blocks)
        apart_some |= len(got) > 3
    assert merged_some and apart_some


def test_solved_job_poses_at_once_are_format_transforms_of_each(monkeypatch: pytest.MonkeyPatch) -> None:
    """The solved job's global transforms written by one T_to_rt over the 6-number ones are each
    one's format_transform (bit for bit), 7 and 12 numbers by format_transform itself; the used
    frames passed in give the job they give when found again."""
    from pixart_cli import geometry

    seen: dict[str, Any] = {}
    real = stage.assemble

    def keep(*a: Any, **k: Any) -> Any:
        seen["args"] = a
        return real(*a, **k)

    monkeypatch.setattr(stage, "assemble", keep)
    path = ROOT / "samples" / "out" / "job.json"
    stage.run(io.read_json(path), path.parent)
    pj, sol, mp = seen["args"][:3]
    problem = sol.problem
    names = list(mp.pose)
    assert len(names) >= 3
    for k, n in enumerate(names):   # each format once at least
        pj.poses[n].fmt = (6, 7, 12, 3)[k % 4]
    used = [rs._used_frames(problem, si) for si in range(len(problem.sequences))]
    job = rs._solved_job(pj, problem, mp, used)
    assert job == rs._solved_job(pj, problem, mp)
    by_name = {t["name"]: t for t in job["transformations"]}
    for n in names:
        fmt = pj.poses[n].fmt if pj.poses[n].fmt in (6, 7, 12) else 6
        want = geometry.format_transform(problem.poses[mp.pose[n]].T, fmt)
        assert len(by_name[n]["value"]) == fmt
        assert by_name[n]["value"] == want and all(type(x) is float for x in by_name[n]["value"])
    assert rs._board_poses(problem, mp, used) == rs._board_poses(problem, mp)


def test_assembly_finds_each_sequences_used_frames_once(monkeypatch: pytest.MonkeyPatch) -> None:
    """The board poses and the solved job share one look for each sequence's used frames."""
    a, k = _assemble_args(ROOT / "samples" / "out" / "job.json", monkeypatch)
    calls: list[int] = []
    used = rs._used_frames

    def count(problem: Any, si: int) -> list[int]:
        calls.append(si)
        return used(problem, si)

    monkeypatch.setattr(rs, "_used_frames", count)
    result = rs.assemble(*a, **k)
    assert sorted(calls) == list(range(len(a[1].problem.sequences))) and calls
    assert result.board_poses and result.job is not None


def test_largest_are_the_stable_sorts_first() -> None:
    """The worst residuals' selection is the first k of the stable sort of -values: ties (many)
    in index order, fewer values than k, a NaN."""
    rng = np.random.default_rng(5)
    for trial in range(300):
        n = int(rng.integers(0, 60))
        v = rng.integers(0, 6, n).astype(float) if trial % 2 else rng.random(n)
        if trial % 7 == 0 and n:
            v[int(rng.integers(0, n))] = np.nan
        for k in (1, 5, 20):
            assert rs._largest(v, k) == np.argsort(-v, kind="stable")[:k].tolist()
