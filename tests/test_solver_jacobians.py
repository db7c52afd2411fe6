"""Analytic Jacobians of the solver's residuals against central finite differences, for every link
kind (global pose / sequence, direct / inverse), planar sequences, priors and every camera model in
the registry."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from pixart_cli import cameras
from pixart_cli.geometry import rotvec_to_matrix
from pixart_cli.solver import CameraVar, Link, ObsBlock, PoseVar, Problem, SequenceVar
from pixart_cli.solver.layout import Layout
from pixart_cli.solver.residuals import evaluate_block, evaluate_priors

# Every registered model, always: a model whose module fails to import must fail these tests (at
# cameras.get), not be dropped from them silently.
MODELS = sorted(cameras.MODELS)


def test_every_registered_model_imports() -> None:
    for name, meta in cameras.MODELS.items():
        module = importlib.import_module(meta.module)
        assert module.MODEL.params == meta.params, name


def _values(model: str, rng: np.random.Generator) -> np.ndarray:
    """Plausible intrinsics: the model's pinhole match with small, non-zero distortion terms."""
    mdl = cameras.get(model)
    v = np.array(mdl.from_pinhole(600.0, 610.0, 320.0, 240.0), dtype=float)
    lo, hi = mdl.bounds()
    for j, nm in enumerate(mdl.params):
        if nm not in ("fu", "fv", "fx", "fy", "u0", "v0", "cx", "cy"):
            v[j] = np.clip(v[j] + rng.uniform(0.02, 0.08), lo[j] + 1e-3, hi[j] - 1e-3)
    return v


def _T(rng: np.random.Generator, t_scale: float = 0.3, r_scale: float = 0.3) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotvec_to_matrix(rng.normal(0, r_scale, 3))
    T[:3, 3] = rng.normal(0, t_scale, 3)
    return T


def _problem(model: str, chain: list[Link], planar: bool, seed: int = 0) -> Problem:
    """One camera looking at a board ~2 m ahead through the given chain. The chain's poses are
    random; the sequence poses are chosen so the composed transform puts the board in view."""
    rng = np.random.default_rng(seed)
    poses = [PoseVar(f"p{i}", _T(rng)) for i in range(3)]
    K = 5
    board = np.array([[0, 0.12, 0], [0, 0, 0], [0.262, 0, 0], [0.262, 0.12, 0], [0.1, 0.05, 0]])
    # desired camera-from-board transforms, then solve for the sequence transform
    seqT = np.zeros((K, 4, 4))
    for k in range(K):
        Td = np.eye(4)
        Td[:3, :3] = rotvec_to_matrix(rng.normal(0, 0.3, 3))
        Td[:3, 3] = [rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(1.5, 2.5)]
        pre, post = np.eye(4), np.eye(4)
        seen = False
        for lk in chain:
            A = poses[lk.index].T if lk.kind == "pose" else None
            if A is not None and not lk.direct:
                A = np.linalg.inv(A)
            if lk.kind == "seq":
                seen = True
                seq_direct = lk.direct
                continue
            if seen:
                post = post @ A
            else:
                pre = pre @ A
        S = np.linalg.inv(pre) @ Td @ np.linalg.inv(post)
        seqT[k] = S if seq_direct else np.linalg.inv(S)
    planar_z = None
    if planar:
        # a planar sequence is [x, y, theta] at a fixed z: make it so, then move the first link
        # (a pose) or the plane height (a sequence first) so the board is ~2 m in front
        for k in range(K):
            seqT[k] = np.eye(4)
            seqT[k][:3, :3] = rotvec_to_matrix([0, 0, rng.uniform(-3, 3)])
            seqT[k][:3, 3] = [rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 0.0]
        planar_z = 0.0
        first = chain[0]
        if first.kind == "pose":
            rest = np.eye(4)
            for lk in chain[1:]:
                A = seqT[0] if lk.kind == "seq" else poses[lk.index].T
                rest = rest @ (A if lk.direct else np.linalg.inv(A))
            Td = np.eye(4)
            Td[:3, 3] = [0.0, 0.0, 2.0]
            P = Td @ np.linalg.inv(rest)
            poses[first.index].T = P if first.direct else np.linalg.inv(P)
        else:
            planar_z = 2.0 if first.direct else -2.0
            for k in range(K):
                seqT[k][2, 3] = planar_z
    frame = np.repeat(np.arange(K), len(board))
    point = np.tile(np.arange(len(board)), K)
    X = board[point]
    mdl = cameras.get(model)
    cam = CameraVar("c0", model, _values(model, rng), np.zeros(mdl.n_params, dtype=bool))
    blk = ObsBlock(0, chain, 0, frame, point, X, np.zeros((len(X), 2)) + 300.0,
                   rng.uniform(0.5, 2.0, len(X)))
    return Problem([cam], poses, [SequenceVar("board", seqT, planar_z=planar_z)], [blk])


CHAINS = {
    "inv_pose+seq": [Link("pose", 0, False), Link("seq", 0, True)],
    "pose+inv_seq": [Link("pose", 0, True), Link("seq", 0, False)],
    "seq_only": [Link("seq", 0, True)],
    "inv_seq_only": [Link("seq", 0, False)],
    "pose+invpose+seq+pose": [Link("pose", 1, True), Link("pose", 0, False), Link("seq", 0, True),
                              Link("pose", 2, True)],
    "repeated_pose": [Link("pose", 0, True), Link("seq", 0, True), Link("pose", 0, False)],
}


def _fd_check(prob: Problem, h: float = 1e-6) -> None:
    lay = Layout(prob)
    st = lay.initial_state()
    e = evaluate_block(lay, st, 0)
    assert e.valid.all(), "test problem should be fully projectable"
    assert e.Jg is not None
    gcols = lay.blocks[0].gcols
    dof = lay.seq_dof[0]
    K = lay.seq_nfree[0]

    def res(dg: np.ndarray, db: np.ndarray | None) -> np.ndarray:
        return evaluate_block(lay, lay.retract(st, dg, [db]), 0, jac=False).r

    # Central differences: truncation O(h^2 r''') ~ 1e-9 relative; rounding ~ eps |uv/sigma| / h
    # absolute (uv ~ 600 px). So 1e-5 relative to the column's scale plus 100x the rounding bound:
    # it still catches any sign or missing term (those are O(1) relative errors).
    blk = prob.blocks[0]
    rnd = 100 * np.finfo(float).eps * float(np.max(np.abs(blk.uv) / blk.sigma[:, None]) + 1e3) / h
    for j, col in enumerate(gcols):
        dg = np.zeros(lay.n_global)
        dg[col] = h
        num = (res(dg, None) - res(-dg, None)) / (2 * h)
        ana = e.Jg[:, :, j]
        scale = max(np.abs(ana).max(), np.abs(num).max(), 1e-6)
        assert np.allclose(num, ana, atol=1e-5 * scale + rnd), f"global column {lay.names[col]}"
    if dof:
        assert e.Js is not None
        bidx = lay.blocks[0].bidx
        for k in range(K):
            for j in range(dof):
                db = np.zeros((K, dof))
                db[k, j] = h
                num = (res(np.zeros(lay.n_global), db) - res(np.zeros(lay.n_global), -db)) / (2 * h)
                ana = np.where((bidx == k)[:, None], e.Js[:, :, j], 0.0)
                scale = max(np.abs(ana).max(), 1e-6)
                assert np.allclose(num, ana, atol=1e-5 * scale + rnd), f"board frame {k} dof {j}"


@pytest.mark.parametrize("model", MODELS)
def test_camera_models_through_solver(model: str) -> None:
    _fd_check(_problem(model, CHAINS["inv_pose+seq"], False, seed=1))


CHAIN_CASES = [(c, p) for c in sorted(CHAINS) for p in (False, True)
               # a conjugated planar pose cannot be placed in view by moving one link
               if not (p and c == "repeated_pose")]


@pytest.mark.parametrize("chain,planar", CHAIN_CASES)
def test_chain_kinds(chain: str, planar: bool) -> None:
    model = "eucm" if "eucm" in MODELS else MODELS[0]
    _fd_check(_problem(model, CHAINS[chain], planar, seed=2))


def test_fixed_intrinsics_and_constant_poses_have_no_columns() -> None:
    prob = _problem(MODELS[0], CHAINS["pose+invpose+seq+pose"], False, seed=3)
    prob.cameras[0].fixed[:2] = True
    prob.poses[1].constant = True
    lay = Layout(prob)
    n_cam = cameras.get(MODELS[0]).n_params - 2
    assert lay.n_global == n_cam + 2 * 6
    assert not any(nm.startswith("pose:p1.") for nm in lay.names)
    _fd_check(prob)


def test_prior_jacobians() -> None:
    rng = np.random.default_rng(4)
    prob = _problem(MODELS[0], CHAINS["inv_pose+seq"], False, seed=4)
    cam = prob.cameras[0]
    cam.prior_mean = cam.values + rng.normal(0, 1, len(cam.values))
    cam.prior_sigma = np.full(len(cam.values), 2.0)
    cam.prior_sigma[0] = np.inf           # no prior on that entry
    pose = prob.poses[0]
    pose.prior_T = pose.T @ _T(rng, 0.1, 0.4)
    pose.prior_sigma_m = np.array([0.01, 0.02, 0.05])
    pose.prior_sigma_rad = np.array([0.01, np.nan, 0.03])
    lay = Layout(prob)
    st = lay.initial_state()
    pe = evaluate_priors(lay, st)
    assert len(pe.r) == (len(cam.values) - 1) + 3 + 2
    assert pe.J is not None
    h = 1e-6
    for col in range(lay.n_global):
        dg = np.zeros(lay.n_global)
        dg[col] = h
        num = (evaluate_priors(lay, lay.retract(st, dg, [None]), False).r
               - evaluate_priors(lay, lay.retract(st, -dg, [None]), False).r) / (2 * h)
        assert np.allclose(num, pe.J[:, col], atol=1e-6 * max(1.0, np.abs(pe.J[:, col]).max()))
    # the rotation prior residual is log(R_p^T R)/sigma, so the identity prior gives zero
    pose.prior_T = pose.T.copy()
    assert np.allclose(evaluate_priors(Layout(prob), Layout(prob).initial_state(), False).r[-5:], 0)
