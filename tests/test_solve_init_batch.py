"""The initialisation's batched steps (pixart_cli/solve/init.py, candidates.py, consensus.py, batch.py) against the
one-at-a-time computations they replace and against known truth."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from pixart_cli import cameras, geometry
from pixart_cli.solve import consensus as cons
from pixart_cli.solve.batch import FrameViews
from pixart_cli.solve.candidates import (
    CandStack,
    edge_candidates,
    observation_candidates,
    pnp_candidates,
)
from pixart_cli.solve.jobio import parse
from tests.conftest import SAMPLES


@pytest.fixture(scope="module")
def sample_job():
    path = SAMPLES / "out" / "job.json"
    return parse(json.loads(path.read_text()), path.parent, "job")


def _placed(pj):
    """The sample's candidates, its blocks with candidates and the transforms the spanning tree
    places, as the initialisation has them before its frames are posed."""
    from pixart_cli.solve import init

    values = [c.values.copy() for c in pj.cams]
    cands = observation_candidates(pj, values)
    seq = pj.blocks[0].seq
    blocks = [i for i, b in enumerate(pj.blocks) if b.seq == seq and cands[i]]
    T = init._pose_values(pj)
    init._init_sequence(pj, seq, blocks, cands, T, set(), set(), place=True)
    return values, cands, seq, blocks, T



def test_candidates_equal_one_view_at_a_time(sample_job) -> None:
    """Every view of the job posed in one stack per point count gives, per block and frame, the
    same candidates in the same order as posing that view alone (pnp_candidates), to rounding."""
    pj = sample_job
    values = [c.values.copy() for c in pj.cams]
    cands = observation_candidates(pj, values)
    n_views = 0
    for b, cand in zip(pj.blocks, cands, strict=True):
        assert list(cand) == sorted(cand)
        for f in np.unique(b.frame).tolist():
            rows = np.flatnonzero(b.frame == f)
            one = pnp_candidates(pj.cams[b.camera].model, values[b.camera], b.X[rows], b.uv[rows]) \
                if len(rows) >= 4 else []
            got = cand.get(f, [])
            assert len(got) == len(one), (b.index, f)
            for x, y in zip(got, one, strict=True):
                assert np.max(np.abs(x - y)) < 1e-12
            n_views += bool(one)
    assert n_views > 100   # the sample's 80 presses, seen by 4 cameras


def test_edge_candidates_are_every_pair_of_each_shared_frame() -> None:
    """Tb B_b^-1 B_a Ta^-1 for each shared frame, b's candidate then a's, as the explicit loop."""
    rng = np.random.default_rng(1)

    def rand_T(n: int) -> list[np.ndarray]:
        return list(geometry.rt_to_T(np.c_[rng.normal(size=(n, 3)), rng.normal(size=(n, 3)) * 0.5]))

    a = {f: rand_T(int(rng.integers(1, 3))) for f in (1, 2, 4, 7, 9)}
    b = {f: rand_T(int(rng.integers(1, 3))) for f in (0, 2, 4, 5, 9)}
    Ba, Bb = rand_T(1)[0], rand_T(1)[0]
    fid, Ms, n = edge_candidates(CandStack.of(a), CandStack.of(b), geometry.invert(Bb) @ Ba)
    want = [(k, Tb @ geometry.invert(Bb) @ Ba @ geometry.invert(Ta))
            for k, f in enumerate(sorted(a.keys() & b.keys())) for Tb in b[f] for Ta in a[f]]
    assert n == 3
    assert fid.tolist() == [k for k, _ in want]
    assert np.max(np.abs(Ms - np.asarray([M for _, M in want]))) < 1e-12


def test_consensus_finds_the_transform_most_frames_agree_on() -> None:
    """40 frames: 30 with one candidate near the truth (5 mrad, 5 mm) and a decoy of their own (as a
    view's mirror pose), 10 with two wrong candidates (one of a second, smaller cluster). The consensus is the truth to the noise and
    counts the 30 agreeing frames; the frames' order of candidates does not matter."""
    rng = np.random.default_rng(2)
    truth = geometry.rt_to_T([0.4, -0.2, 0.1, 0.1, -0.3, 0.2])
    other = geometry.rt_to_T([-0.5, 0.3, 0.2, 1.2, 0.4, -0.9])

    def near(T: np.ndarray, s: float) -> np.ndarray:
        return T @ geometry.rt_to_T(np.r_[rng.normal(size=3) * s, rng.normal(size=3) * s])

    per = []
    for i in range(40):
        if i % 4:
            c = [near(truth, 0.005), geometry.rt_to_T(rng.normal(size=6))]   # a decoy of its own
        else:
            c = [near(other, 0.005), geometry.rt_to_T(rng.normal(size=6))]
        per.append(c[::-1] if i % 3 == 0 else c)
    cons.set_scale_hint(0.2)
    fid = np.repeat(np.arange(len(per)), [len(c) for c in per])
    H, n_in = cons.consensus_stack(fid, np.asarray([M for c in per for M in c]), len(per))
    assert n_in == 30
    assert np.linalg.norm(geometry.matrix_to_rotvec(H[:3, :3].T @ truth[:3, :3])) < 0.005
    assert np.linalg.norm(H[:3, 3] - truth[:3, 3]) < 0.005


def test_pose_distances_equal_one_hypothesis_at_a_time() -> None:
    rng = np.random.default_rng(3)
    Hs = geometry.rt_to_T(rng.normal(size=(5, 6)))
    Ms = geometry.rt_to_T(rng.normal(size=(50, 6)))
    D = cons.pose_distances(Hs, Ms)
    for k, H in enumerate(Hs):
        rot = np.arccos(np.clip((np.einsum("ij,nij->n", H[:3, :3], Ms[:, :3, :3]) - 1) / 2, -1, 1))
        tol = cons.TRANS_TOL_REL * np.linalg.norm(H[:3, 3]) + 0.05 * max(1e-3, cons._scale_hint[0])
        tr = np.linalg.norm(Ms[:, :3, 3] - H[:3, 3], axis=1) / tol
        assert np.allclose(D[k], np.maximum(rot / cons.ROT_TOL_RAD, tr), rtol=1e-12, atol=1e-12)


def test_pose_distance_pairs_are_the_diagonal_of_pose_distances() -> None:
    rng = np.random.default_rng(4)
    Hs = geometry.rt_to_T(rng.normal(size=(40, 6)))
    Ms = geometry.rt_to_T(rng.normal(size=(40, 6)))
    assert np.allclose(cons.pose_distance_pairs(Hs, Ms), np.diag(cons.pose_distances(Hs, Ms)),
                       rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("far", [False, True], ids=["as refined", "a far twin in even frames"])
def test_partial_frames_keep_each_frames_best_candidate_unless_ambiguous(sample_job, monkeypatch,
                                                                         far) -> None:
    """The sample's 3-LED presses: the poses partial_frames adds (every frame's at once) are, frame by
    frame, its refined candidate of the smallest RMS (the first on ties), unless a candidate that
    fits about as well (within 3x + 0.5 px) lies far from it (the limit on the RMS lifted here).
    The sample's candidates of a frame all refine to one pose; ``far``: the last candidate of every
    even frame turned by 1 rad at the same RMS, which makes those frames ambiguous."""
    from pixart_cli.solve import init, partial

    seen: dict[str, np.ndarray] = {}
    orig = FrameViews.refine

    def refine(self, frames, S0, flat, iterations=100):
        S, rms = orig(self, frames, S0, flat, iterations)
        cf = np.asarray(frames)
        if far:
            for f in set(cf[cf % 2 == 0].tolist()):
                j = np.flatnonzero(cf == f)[-1]
                S[j] = S[j] @ geometry.rt_to_T(np.array([0.0, 0, 0, 1.0, 0, 0]))
                rms[j] = rms[cf == f].min()
        seen.update(cf=cf, S=S, rms=rms)
        return S, rms

    monkeypatch.setattr(FrameViews, "refine", refine)
    monkeypatch.setattr(partial, "PARTIAL_MAX_RMS_PX", 1e9)
    pj = sample_job
    _, seq_T = init.initialise(pj, [c.values.copy() for c in pj.cams])
    cf, S, rms = seen["cf"], seen["S"], seen["rms"]
    expect = {}
    for f in sorted(set(cf.tolist())):
        k = [i for i in range(len(cf)) if cf[i] == f]
        b = min(k, key=lambda i: (rms[i], i))
        good = [i for i in k if rms[i] <= partial.PARTIAL_AMBIGUITY * rms[b] + 0.5]
        if all(cons.pose_distances(S[b][None], S[[i]])[0, 0] <= 1.0 for i in good):
            expect[f] = S[b]
    got = {f: T for frames in seq_T.values() for f, T in frames.items() if f in expect or f in set(cf.tolist())}
    n_frames = len(set(cf.tolist()))
    assert got.keys() == expect.keys()
    assert len(expect) == n_frames if not far else 0 < len(expect) < n_frames
    for f, T in expect.items():
        np.testing.assert_array_equal(got[f], T)


@pytest.mark.parametrize("other", ["pinhole", "radtan"])
def test_frame_views_project_each_point_with_its_own_camera(sample_job, other: str) -> None:
    """Rows of several cameras projected in one pass (EUCM's formulas broadcast over per-point
    parameters) equal each camera's own project_jacobian, also when one camera has another model
    (pinhole: broadcast as well; radtan: per camera)."""
    pj = copy.deepcopy(sample_job)
    values = [c.values.copy() for c in pj.cams]
    fx, fy, cx, cy = cameras.get("eucm").pinhole(values[1])
    pj.cams[1].model = other
    values[1] = cameras.get(other).from_pinhole(fx, fy, cx, cy)
    T = {n: p.T for n, p in pj.poses.items()}
    seq = pj.blocks[0].seq
    fv = FrameViews(pj, seq, values, T, identity_missing=True)
    assert len(set(fv.cam.tolist())) == len(pj.cams)
    rows = np.arange(len(fv.cam))[::-1]   # not grouped by camera
    P = fv.Y[rows] + np.array([0.0, 0.0, 2.5])
    uv, ok, J = fv.project(rows, P, jac=True)
    assert J is not None and ok.sum() > 0.9 * len(rows)
    for c in range(len(pj.cams)):
        m = fv.cam[rows] == c
        uv_c, ok_c, J_c, _ = cameras.get(pj.cams[c].model).project_jacobian(values[c], P[m])
        assert np.array_equal(ok[m], ok_c)
        assert np.allclose(uv[m][ok_c], uv_c[ok_c], rtol=1e-14, atol=1e-9)
        assert np.allclose(J[m], J_c, rtol=1e-14, atol=1e-12)
    uv2, ok2, J2 = fv.project(rows, P)
    assert J2 is None and np.array_equal(ok2, ok) and np.allclose(uv2[ok], uv[ok], rtol=0, atol=1e-9)


def test_starts_defer_the_guesses_but_keep_the_order(sample_job, monkeypatch) -> None:
    """The rig's guesses score far above the spanning tree on the sample (~160x before refinement):
    they are refined only when the solve reaches them (Starts keeps them pending), and the starts,
    once all finished, are the same and in the same order as with no deferral at all."""
    from pixart_cli.solve import init

    pj = sample_job
    values = [c.values.copy() for c in pj.cams]
    calls: list[bool] = []
    orig = init._initialise_with

    def counted(*a, **k):
        calls.append(bool(k.get("use_data")))
        return orig(*a, **k)

    with monkeypatch.context() as m:
        m.setattr(init, "_initialise_with", counted)
        s = init.starts(pj, values)
        first = s[0]
        assert calls == [True]          # only the spanning tree so far
        everything = list(s)
        assert calls == [True, False]   # the guesses, once reached
    with monkeypatch.context() as m:
        m.setattr(init, "REFINE_DEFER", float("inf"))   # never deferred: scored up front
        eager = list(init.starts(pj, values))
    assert first[0] == "spanning tree"
    assert [x[0] for x in everything] == [x[0] for x in eager] == ["spanning tree", "pose values"]
    for (_, Ta, Sa), (_, Tb, Sb) in zip(everything, eager, strict=True):
        assert all(np.array_equal(Ta[n], Tb[n]) for n in Ta)
        assert all(np.array_equal(Sa[q][f], Sb[q][f]) for q in Sa for f in Sa[q])


def test_spread_is_distinct_and_covers_the_range() -> None:
    """The consensus's hypotheses: distinct, within range, in every tenth of it, and not all of one
    residue for the candidates' periods (2 or 4 mirror combinations per frame)."""
    for n in (121, 500, 8000):
        idx = cons.spread(n, cons.HYPOTHESES)
        assert len(idx) == len(set(idx.tolist())) == cons.HYPOTHESES
        assert idx.min() >= 0 and idx.max() < n
        assert len(np.unique(idx * 10 // n)) == 10
        for period in (2, 4):
            assert len(np.unique(idx % period)) == period


def test_frame_views_count_the_cameras_of_each_frame(sample_job) -> None:
    """n_cameras per frame equals the distinct cameras of its rows, counted one frame at a time."""
    pj = sample_job
    T = {n: p.T for n, p in pj.poses.items()}
    fv = FrameViews(pj, pj.blocks[0].seq, [c.values for c in pj.cams], T, identity_missing=True)
    want = [len(set(fv.cam[fv.frame == f].tolist())) for f in fv.ids]
    assert fv.n_cameras().tolist() == want
    assert max(want) >= 3 and min(want) == 1   # the sample has presses seen by 1 to 4 cameras


@pytest.mark.parametrize("tree", [True, False], ids=["spanning tree", "pose values"])
def test_refinement_rounds_are_scored_on_a_sample_first(sample_job, monkeypatch, tree) -> None:
    """With more than 2 PRESCORE_FRAMES frames (set to 8 here; the sample has 67) a refinement
    round is scored on every k-th frame first and on all frames only when that sample improves:
    every full scoring after the first follows a sample score below the previous sample's, the
    frames returned are those of the best full scoring, and below the size limit every round is
    scored in full only (the rounds of before)."""
    from pixart_cli.solve import init

    pj = sample_job
    values = [c.values.copy() for c in pj.cams]
    cands = observation_candidates(pj, values)
    hard = {n for n, p in pj.poses.items() if p.constant}
    seq = pj.blocks[0].seq
    blocks = [i for i, b in enumerate(pj.blocks) if b.seq == seq and cands[i]]
    T0 = init._pose_values(pj)
    if tree:
        init._init_sequence(pj, seq, blocks, cands, T0, hard, set(hard), place=True)
    log: list[tuple[bool, float]] = []
    orig, orig_part = init._init_frames_scored, init._part_score

    def logged(*a, **k):   # every scoring (init._init_frames too) goes through this one
        out = orig(*a, **k)
        log.append((k.get("frames", a[6] if len(a) > 6 else None) is not None, out[1]))
        return out

    def part(best, frames):   # the first sample's score: its share of the first full scoring
        out = orig_part(best, frames)
        log.append((True, out))
        return out

    def refine(prescore: int) -> tuple[list[tuple[bool, float]], float]:
        log.clear()
        T = {n: (None if t is None else t.copy()) for n, t in T0.items()}
        with monkeypatch.context() as m:
            m.setattr(init, "_init_frames_scored", logged)
            m.setattr(init, "_part_score", part)
            m.setattr(init, "PRESCORE_FRAMES", prescore)
            _, score = init._refine(pj, seq, blocks, cands, values, T, hard)
        return list(log), score

    full, full_score = refine(1000)
    assert not any(sub for sub, _ in full) and full_score == min(s for _, s in full)
    sampled, score = refine(8)
    assert [sub for sub, _ in sampled[:2]] == [False, True]   # the unrefined frames, then their sample
    last_sub = sampled[1][1]
    for k in range(2, len(sampled)):
        sub, value = sampled[k]
        if not sub:   # a full scoring only right after a better sample
            assert sampled[k - 1][0] and sampled[k - 1][1] < last_sub
            last_sub = sampled[k - 1][1]
    assert score == min(s for sub, s in sampled if not sub) <= sampled[0][1]


def test_a_samples_share_of_a_scoring_is_its_score_to_the_bit(sample_job) -> None:
    """The refinement's first sample score is taken from the full scoring it follows
    (init._part_score): the same value, to the bit, as scoring those frames again with the same
    views; over every frame it is the full score."""
    from pixart_cli.solve import init

    pj = sample_job
    values, cands, seq, blocks, T = _placed(pj)
    fv = FrameViews(pj, seq, values, T, blocks=blocks, identity_missing=True)
    frames, score, best = init._init_frames_scored(pj, seq, blocks, cands, values, T, views=fv)
    ids = np.asarray(sorted(frames), dtype=np.int64)
    assert list(best[0]) == list(ids) and init._part_score(best, ids) == score
    for k in (2, 3, 7):
        sub = ids[::k]
        again = init._init_frames(pj, seq, blocks, cands, values, T, frames=sub, views=fv,
                                  score_only=True)[1]
        assert init._part_score(best, sub) == again > 0


def test_flatten_pose_of_a_stack_is_the_nearest_flat_pose_of_each() -> None:
    """A floor sequence's candidates flattened all at once: each output is a rotation about z
    (upside down when the board faced down: z axis -z), at the given height, with the input's x, y
    and the yaw of its x axis; a single pose gives the stack's row."""
    from pixart_cli.solve.chains import flatten_pose

    rng = np.random.default_rng(3)
    S = geometry.rt_to_T(np.c_[rng.normal(size=(200, 3)), rng.normal(size=(200, 3))])
    F = flatten_pose(S, 0.45)
    R = F[:, :3, :3]
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)
    down = S[:, 2, 2] < 0
    assert 20 < down.sum() < 180
    assert np.allclose(R[:, 2, 2], np.where(down, -1.0, 1.0)) and np.allclose(R[:, 2, :2], 0.0)
    assert np.allclose(F[:, :2, 3], S[:, :2, 3]) and np.allclose(F[:, 2, 3], 0.45)
    yaw_in = np.arctan2(S[:, 1, 0], S[:, 0, 0])
    assert np.allclose(np.arctan2(F[:, 1, 0], F[:, 0, 0]), yaw_in)
    assert np.array_equal(flatten_pose(S[7], 0.45), F[7])


def test_frame_refinement_reaches_least_squares_minimum(sample_job) -> None:
    """FrameViews.refine (all candidates at once, stopping at a relative cost decrease of
    REFINE_FTOL) ends where scipy's least_squares ends on the same pixel errors of every view of
    each frame: RMS within 1e-4 of it (the stop rule allows ~1e-6 of the cost), poses within
    1e-4 m and 1e-4 rad, from starts perturbed by ~2 cm and ~2 degrees."""
    from scipy.optimize import least_squares

    from pixart_cli.solve import init

    pj = sample_job
    values, cands, seq, blocks, T = _placed(pj)
    frames, _ = init._init_frames(pj, seq, blocks, cands, values, T)
    fv = FrameViews(pj, seq, values, T)
    ids = np.asarray(sorted(frames), dtype=np.int64)[:12]
    rng = np.random.default_rng(5)
    S0 = np.asarray([frames[int(f)] for f in ids]) @ geometry.rt_to_T(
        np.c_[rng.normal(scale=0.02, size=(len(ids), 3)), rng.normal(scale=0.035, size=(len(ids), 3))])
    S, rms = fv.refine(ids, S0, flat=False)

    def errors(x: np.ndarray, f: int) -> np.ndarray:
        Sx = S0[f] @ geometry.rt_to_T(x)
        rows, _ = fv.gather(np.asarray([ids[f]]))
        P = np.einsum("nij,nj->ni", fv.Ra[rows], (fv.Y[rows] @ Sx[:3, :3].T) + Sx[:3, 3]) + fv.ta[rows]
        uv, ok, _ = fv.project(rows, P)
        return np.clip(np.where(ok[:, None], uv - fv.uv[rows], 100.0), -100, 100).ravel()

    for f in range(len(ids)):
        ls = least_squares(errors, np.zeros(6), args=(f,), xtol=1e-14, ftol=1e-14, gtol=1e-14)
        want = np.sqrt(np.mean(ls.fun.reshape(-1, 2) ** 2) * 2)
        assert abs(rms[f] - want) <= 1e-4 * want + 1e-9, (f, rms[f], want)
        S_ls = S0[f] @ geometry.rt_to_T(ls.x)
        assert np.max(np.abs(S[f][:3, 3] - S_ls[:3, 3])) < 1e-4
        assert np.max(np.abs(S[f][:3, :3] - S_ls[:3, :3])) < 1e-4


def test_frame_views_with_new_heads_equal_a_fresh_build(sample_job) -> None:
    """FrameViews.with_heads (the refinement rounds move cameras, the rows stay) scores every
    candidate as FrameViews built from scratch at the moved cameras does, leaves the original
    as it was, and brings in a block whose chain had no value before."""
    from pixart_cli.solve.candidates import stack_of

    pj = sample_job
    values, cands, seq, blocks, T = _placed(pj)
    f = np.concatenate([np.repeat(stack_of(cands[i]).frames, stack_of(cands[i]).count) for i in blocks])
    S = np.concatenate([stack_of(cands[i]).C for i in blocks])
    fv = FrameViews(pj, seq, values, T, blocks=blocks, identity_missing=True)
    before = fv.score(f, S)
    moved = dict(T)
    name = next(n for n in T if T[n] is not None and n.startswith("T_ref_cam") and not pj.poses[n].constant)
    moved[name] = T[name] @ geometry.rt_to_T(np.array([0.03, -0.02, 0.01, 0.02, 0.01, -0.03]))
    again = fv.with_heads(moved)
    fresh = FrameViews(pj, seq, values, moved, blocks=blocks, identity_missing=True)
    np.testing.assert_array_equal(again.score(f, S), fresh.score(f, S))   # the same rows, to the bit
    assert not np.allclose(again.score(f, S), before)   # the move is seen ...
    np.testing.assert_array_equal(fv.score(f, S), before)   # ... by the copy only
    assert again.Y is fv.Y and again.uv is fv.uv
    unknown = dict(T)
    unknown[name] = None
    partial_fv = FrameViews(pj, seq, values, unknown)   # that camera's block left out
    assert len(partial_fv.frame) < len(fresh.frame)
    back = partial_fv.with_heads(T)
    full = FrameViews(pj, seq, values, T)
    assert len(back.frame) == len(full.frame)
    np.testing.assert_array_equal(back.score(f, S), full.score(f, S))


def test_a_starts_score_is_the_score_of_its_frames(sample_job) -> None:
    """The score a start is ranked by (the refinement's score reused for its full-view frames
    when it covers the same views, plus the partial-view frames) equals scoring its frames from
    scratch over every block (score_frames), to rounding."""
    from pixart_cli.solve import init
    from pixart_cli.solve.partial import score_frames

    pj = sample_job
    values = [c.values.copy() for c in pj.cams]
    cands = observation_candidates(pj, values)
    poses, seq_T, total, later = init._initialise_with(pj, values, cands, set(), use_data=True)
    assert later is None
    direct = sum(score_frames(pj, seq, values, dict(poses), frames) for seq, frames in seq_T.items())
    assert total > 0
    assert abs(total - direct) <= 1e-12 * direct


def _partial_camera_job(tmp_path):
    """The sample rig without pose guesses, cam03 seeing at most 3 LEDs of every press (placed by
    resection, its block without candidates): the views the refinement scores are not all the
    sequence's views."""
    from tests.conftest import run_cli
    from tests.test_solve_synthetic import cam03_partial, write_inputs

    rig, _, sets = cam03_partial(False, presses=60)
    rp, sp = write_inputs(tmp_path, rig, sets)
    run_cli(["job", "--rig", rp, sp, "-o", tmp_path / "job.json"])
    return parse(json.loads((tmp_path / "job.json").read_text()), tmp_path, "job")

def test_a_starts_score_counts_the_views_the_refinement_did_not(tmp_path, monkeypatch) -> None:
    """A camera with partial views only (no candidates: placed after the refinement): the start's
    score is still that of its frames over every block (the refinement's own score is not reused,
    _same_views); reused anyway, it would leave that camera's views out."""
    from pixart_cli.solve import init
    from pixart_cli.solve.partial import score_frames

    pj = _partial_camera_job(tmp_path)
    values = [c.values.copy() for c in pj.cams]
    cands = observation_candidates(pj, values)
    assert sum(1 for c in cands if not c) == 1   # cam03's block

    def scores():
        poses, seq_T, total, _ = init._initialise_with(pj, values, cands, set(), use_data=True)
        direct = sum(score_frames(pj, seq, values, dict(poses), frames) for seq, frames in seq_T.items())
        return total, direct

    total, direct = scores()
    assert abs(total - direct) <= 1e-12 * direct
    monkeypatch.setattr(init, "_same_views", lambda *a: True)
    wrong, direct_again = scores()
    assert direct_again == direct and wrong < (1 - 1e-6) * direct
