"""Solver core on synthetic problems with known truth (pixart_cli.testing.synthetic): Schur step vs
a dense solve, recovery of the truth within the reported sigmas, honest uncertainty over seeds,
outliers, planar boards, inverse links, degenerate data and bounds."""

from __future__ import annotations

import numpy as np
import pytest

from pixart_cli.geometry import matrix_to_rotvec, rotvec_to_matrix
from pixart_cli.solver import Link, SolveOptions, solve
from pixart_cli.solver.layout import Layout
from pixart_cli.solver.lm import _evaluate, point_weights
from pixart_cli.solver.normal import assemble
from pixart_cli.testing.synthetic import lab_problem, make_problem


def errors(prob, truth, sol) -> np.ndarray:
    """truth - estimate over the free global parameters, in the solver's order (the pose error
    as [t_true - t, log(R_true R^T)], the left perturbation the covariance is expressed in)."""
    e: list[float] = []
    for c, cam in enumerate(prob.cameras):
        e += list((truth.values[c] - cam.values)[~cam.fixed])
    for i, p in enumerate(prob.poses):
        if p.constant:
            continue
        Tt, T = truth.T_world_cam[i], p.T
        e += list(Tt[:3, 3] - T[:3, 3]) + list(matrix_to_rotvec(Tt[:3, :3] @ T[:3, :3].T))
    out = np.array(e)
    assert len(out) == len(sol.param_names)
    return out


def z_scores(prob, truth, sol) -> np.ndarray:
    sd = np.sqrt(np.diag(sol.covariance))
    assert np.all(np.isfinite(sd)) and np.all(sd > 0)
    return errors(prob, truth, sol) / sd


def assert_within_sigma(z: np.ndarray) -> None:
    """One seed's z-scores (~30-40 of them, strongly correlated within a camera pose, so ~15
    effective): none beyond 4 sigma (chance ~0.2 % for honest sigmas) and RMS below 2 (an
    overconfidence by 2x fails; honest ones give 0.8-1.6 over seeds, measured)."""
    assert np.abs(z).max() < 4.0, np.abs(z).max()
    assert float(np.sqrt(np.mean(z**2))) < 2.0


def test_schur_step_equals_dense_solve() -> None:
    prob, _ = lab_problem(15, seed=3)
    lay = Layout(prob)
    st = lay.initial_state()
    active = [b.used for b in lay.blocks]
    ev = _evaluate(lay, st, active)
    ne = assemble(lay, ev.blocks, point_weights(prob, ev, active), ev.prior)
    H, g = ne.to_dense()
    D = ne.dense_damping()
    # the dense matrix really is J^T J of the stacked Jacobian: check one entry path via g = J^T r
    assert np.isclose(g @ g, np.concatenate(ne.gradient_parts()) @ np.concatenate(ne.gradient_parts()))
    for lam in (0.0, 1e-3, 10.0):
        hg, hbs, pred = ne.solve(lam)
        h = np.concatenate([hg] + [hb.ravel() for hb in hbs if hb is not None])
        dense = np.linalg.solve(H + lam * np.diag(D), -g)
        # the reduced system is solved by Cholesky in double precision; its condition number here is
        # ~1e10, so agreement to 1e-6 relative to the step norm is what double precision allows
        assert np.allclose(h, dense, atol=1e-6 * np.abs(dense).max()), lam
        assert np.isclose(pred, -(g @ h) - 0.5 * h @ H @ h, rtol=1e-6)


def test_zero_noise_converges_to_truth() -> None:
    prob, truth = lab_problem(60, seed=3, noise_px=0.0)
    sol = solve(prob)
    assert sol.success
    e = errors(prob, truth, sol)
    # exact data: only round-off remains (focal ~1200 px: 1e-6 absolute is ~1e-9 relative)
    assert np.abs(e).max() < 1e-6
    assert sol.final_cost < 1e-12
    assert not any(o.any() for o in sol.outlier)


def test_noisy_recovery_within_three_sigma() -> None:
    prob, truth = lab_problem(100, seed=11)
    sol = solve(prob)
    assert sol.success, sol.message
    z = z_scores(prob, truth, sol)
    assert np.mean(np.abs(z) < 3) >= 0.9
    assert_within_sigma(z)
    assert 0.8 < sol.sigma2 < 1.2      # sigma given = simulated noise: chi2/dof with ~1000 dof


def test_uncertainty_is_honest_over_seeds() -> None:
    zs = []
    for seed in range(10):
        prob, truth = lab_problem(40, seed=100 + seed)
        sol = solve(prob)
        assert sol.success
        zs.append(z_scores(prob, truth, sol))
    z = np.concatenate(zs)
    rms = float(np.sqrt(np.mean(z**2)))
    # ~380 z-scores (correlated within a seed): the RMS of honest ones is 1 +- ~0.1
    assert 0.75 < rms < 1.33, rms
    assert np.mean(np.abs(z) < 3) >= 0.95


@pytest.mark.parametrize("loss", ["linear", "cauchy"])
def test_outliers_are_rejected(loss: str) -> None:
    prob, truth = lab_problem(100, seed=5, outlier_fraction=0.05)
    injected = [np.linalg.norm(b.uv - _clean_uv(prob, truth, b), axis=1) > 5.0 for b in prob.blocks]
    prob.loss = loss
    sol = solve(prob)
    assert sol.success
    flagged = np.concatenate(sol.outlier)
    inj = np.concatenate(injected)
    assert inj.sum() > 30
    # gross outliers are 10-80 px (> 60 sigma): all are found, and no good point is flagged at
    # 5 robust sigmas (Rayleigh tail exp(-12.5) ~ 4e-6 per point)
    # a press seen by few points (6-8) can absorb an outlier in its board pose, so allow a few misses
    # and false alarms there (each ~1 % of the set): a linear fit without rejection fails both
    assert np.mean(flagged[inj]) >= 0.95
    assert np.mean(flagged[~inj]) <= 0.01
    assert_within_sigma(z_scores(prob, truth, sol))


def _clean_uv(prob, truth, blk) -> np.ndarray:
    from pixart_cli import cameras

    c = blk.camera
    Tb = truth.T_world_board[blk.frame]
    Xw = np.einsum("mij,mj->mi", Tb[:, :3, :3], blk.X) + Tb[:, :3, 3]
    Tc = truth.T_world_cam[c]
    Xc = (Xw - Tc[:3, 3]) @ Tc[:3, :3]
    return cameras.get(prob.cameras[c].model).project(truth.values[c], Xc)[0]


def test_planar_board_poses() -> None:
    prob, truth = lab_problem(100, seed=7, planar=True, tilted=0.0)
    prob.poses[0].constant = True
    sol = solve(prob)
    assert sol.success
    assert np.allclose(prob.sequences[0].T[:, 2, 3], 0.45)          # stays on its plane
    # flat boards only: tilt stays as initialised (identity tilt), yaw is free
    R = prob.sequences[0].T[:, :3, :3]
    assert np.allclose(R[:, 2, :], [0, 0, 1], atol=1e-12)
    assert sol.n_free == len(sol.param_names) + 3 * len(prob.sequences[0].T)
    assert_within_sigma(z_scores(prob, truth, sol))


def test_stereo_chain_with_inverse_link() -> None:
    """visgeom's stereo example: camera 1 sees [board], camera 2 sees [xiCam12^-1, board], so
    xiCam12 is the pose of camera 2 in camera 1's frame."""
    rng = np.random.default_rng(2)
    T1 = np.eye(4)
    T2 = np.eye(4)
    T2[:3, :3] = rotvec_to_matrix([0.0, -0.1, 0.02])
    T2[:3, 3] = [0.2, 0.01, 0.0]
    grid = np.array([[i * 0.04, j * 0.04, 0.0] for j in range(4) for i in range(6)])
    boards = []
    for _ in range(20):
        T = np.eye(4)
        # facing the cameras (board z towards -z of camera 1), tilted up to ~30 deg
        T[:3, :3] = rotvec_to_matrix(rng.normal(0, 0.35, 3)) @ rotvec_to_matrix([np.pi, 0, 0])
        T[:3, 3] = [rng.uniform(-0.2, 0.3), rng.uniform(-0.15, 0.1), rng.uniform(0.8, 1.4)]
        boards.append(T)
    vals = [np.array([0.4, 1.1, 600.0, 602.0, 320.0, 240.0]), np.array([0.45, 1.1, 610.0, 609.0, 316.0, 244.0])]
    fixed = np.array([False, True, False, False, False, False])
    prob, truth = make_problem(np.array([T1, T2]), "eucm", vals, np.array(boards), rng,
                               noise_px=0.2, board=grid, fixed=fixed, image=(640, 480),
                               max_led_angle=1.5)
    assert prob.blocks[0].camera == 0 and prob.blocks[1].camera == 1
    prob.blocks[0].chain = [Link("seq", 0, True)]
    prob.poses = prob.poses[1:]                               # only xiCam12 remains, free
    prob.blocks[1].chain = [Link("pose", 0, False), Link("seq", 0, True)]
    truth.T_world_cam = truth.T_world_cam[1:]
    sol = solve(prob)
    assert sol.success
    assert_within_sigma(z_scores(prob, truth, sol))
    assert abs(prob.poses[0].T[0, 3] - 0.2) < 5e-3       # baseline recovered to a few mm


def test_alpha_zero_reports_beta_unobservable() -> None:
    prob, truth = lab_problem(60, seed=8, model="eucm")
    # regenerate with alpha = 0 (EUCM is then a pinhole and beta has no effect)
    rng = np.random.default_rng(8)
    vals = [np.array([0.0, 1.0, *v[2:]]) for v in truth.values]
    fixed = np.array([True, False, False, False, False, False])
    prob, truth = make_problem(truth.T_world_cam, "eucm", vals, truth.T_world_board, rng,
                               fixed=fixed)
    sol = solve(prob)
    assert sol.success
    betas = {f"cam{c:02d}.beta" for c in range(len(prob.cameras))}
    unobs = {w.components[0][0] for w in sol.weak_directions
             if w.level == "unobservable" and len(w.components) == 1}
    assert betas <= unobs
    i = [sol.param_names.index(b) for b in sorted(betas)]
    assert np.isnan(sol.covariance[i][:, i]).all()
    others = [k for k in range(len(sol.param_names)) if k not in i]
    assert np.isfinite(np.diag(sol.covariance)[others]).all()


def test_alpha_beta_entangled_at_45_degrees() -> None:
    prob, _ = lab_problem(80, seed=9)
    for c in prob.cameras:
        c.fixed[1] = False                                  # free beta (alpha ~0.55)
    sol = solve(prob)
    ent = [w for w in sol.weak_directions if w.level == "entangled"]
    assert len(ent) == len(prob.cameras)
    for w in ent:
        names = {n.split(".")[1]: v for n, v in w.components}
        # the undetermined direction raises one and lowers the other (their product is determined)
        assert set(names) >= {"alpha", "beta"} and names["alpha"] * names["beta"] < 0
    # nothing else in the lab's healthy (tilted) data is reported as unobservable
    assert not [w for w in sol.weak_directions if w.level == "unobservable"]


def test_flat_boards_trade_focal_length_for_height() -> None:
    prob, _ = lab_problem(60, seed=10, model="pinhole", planar=True, tilted=0.0)
    sol = solve(prob, SolveOptions(max_iterations=60))
    bad = [w for w in sol.weak_directions if w.level in ("unobservable", "poor")]
    assert bad
    tops = {n.split(".")[-1] for w in bad for n, _ in w.components[:3]}
    assert {"fx", "tz"} & tops and "tz" in tops


def test_bounds_are_respected() -> None:
    """A strong prior pulls alpha to -0.1, below its bound 0: the solution sits on the bound."""
    prob, truth = lab_problem(60, seed=12)
    for c in prob.cameras:
        c.prior_mean = c.values.copy()
        c.prior_mean[0] = -0.1
        c.prior_sigma = np.full(len(c.values), np.inf)
        c.prior_sigma[0] = 1e-3
    sol = solve(prob)
    assert sol.success
    alphas = np.array([c.values[0] for c in prob.cameras])
    assert np.all(alphas == 0.0)
    assert sorted(sol.extra["at_bound"]) == [f"cam{c:02d}.alpha" for c in range(4)]


def test_gauge_freedom_is_reported() -> None:
    prob, _ = lab_problem(30, seed=13)
    prob.poses[0].constant = False                        # nothing ties the world frame down
    sol = solve(prob, SolveOptions(max_iterations=30, outlier_rejection=False))
    unobs = [w for w in sol.weak_directions if w.level == "unobservable"]
    assert len(unobs) >= 6


def test_pose_prior_pulls_pose() -> None:
    prob, truth = lab_problem(30, seed=14)
    target = truth.T_world_cam[1].copy()
    target[:3, 3] += [0.05, -0.03, 0.1]
    p = prob.poses[1]
    p.prior_T = target
    p.prior_sigma_m = np.full(3, 1e-5)
    p.prior_sigma_rad = np.full(3, 1e-6)
    sol = solve(prob)
    assert sol.success
    assert np.allclose(p.T[:3, 3], target[:3, 3], atol=1e-4)
    assert np.linalg.norm(matrix_to_rotvec(target[:3, :3].T @ p.T[:3, :3])) < 1e-5
    i = sol.param_names.index("pose:cam01.tz")
    assert np.sqrt(sol.covariance[i, i]) < 1e-4          # the prior dominates its sigma


def test_unprojectable_points_are_reported() -> None:
    prob, _ = lab_problem(30, seed=15)
    blk = prob.blocks[1]
    blk.X = blk.X.copy()
    blk.X[:5, 2] = 50.0               # 50 m above the board: behind the ceiling camera
    sol = solve(prob, SolveOptions(outlier_rejection=False))
    assert not sol.valid[1][:5].any()
    assert np.all(sol.residuals[1][:5] == 0.0)
    assert sol.valid[1][5:].all()


def _split_sequences(prob, truth):
    """The same data with the presses split over two sequences (frames < K/2, >= K/2)."""
    from pixart_cli.solver import ObsBlock, SequenceVar

    seq = prob.sequences[0]
    K = len(seq.T)
    h = K // 2
    seqs = [SequenceVar("board_a", seq.T[:h].copy()), SequenceVar("board_b", seq.T[h:].copy())]
    blocks = []
    for b in prob.blocks:
        for s, m in ((0, b.frame < h), (1, b.frame >= h)):
            if m.any():
                blocks.append(ObsBlock(b.camera, [b.chain[0], Link("seq", s, True)], s,
                                       b.frame[m] - (h if s else 0), b.point[m], b.X[m], b.uv[m],
                                       b.sigma[m]))
    prob.sequences = seqs
    prob.blocks = blocks
    return prob


def test_two_sequences_match_one() -> None:
    """Splitting the presses over two sequences changes nothing: same cost and same answer as
    one sequence."""
    import copy

    prob, truth = lab_problem(60, seed=16)
    a = copy.deepcopy(prob)
    b = _split_sequences(copy.deepcopy(prob), truth)
    sa = solve(a, SolveOptions(outlier_rejection=False))
    sb = solve(b, SolveOptions(outlier_rejection=False))
    assert sa.success and sb.success
    assert np.isclose(sa.final_cost, sb.final_cost, rtol=1e-8)
    # both stop at a relative cost change of 1e-10 (~5e-8 absolute): along a direction with sigma s
    # that leaves ~sqrt(2 * 5e-8) s ~ 3e-4 s, so 1 % of a sigma is a safe bound
    sd = np.sqrt(np.diag(sa.covariance))
    xa = np.concatenate([c.values[~c.fixed] for c in a.cameras])
    xb = np.concatenate([c.values[~c.fixed] for c in b.cameras])
    assert np.all(np.abs(xa - xb) < 0.01 * sd[:len(xa)])
    assert np.allclose(np.sqrt(np.diag(sa.covariance)), np.sqrt(np.diag(sb.covariance)), rtol=1e-3)


def test_constant_board_poses() -> None:
    """Known board poses (a constant sequence): only intrinsics and camera poses are solved."""
    prob, truth = lab_problem(40, seed=17)
    prob.sequences[0].T = truth.T_world_board.copy()
    prob.sequences[0].constant = True
    sol = solve(prob)
    assert sol.success
    assert sol.n_free == len(sol.param_names)
    assert np.allclose(prob.sequences[0].T, truth.T_world_board)
    assert_within_sigma(z_scores(prob, truth, sol))


def test_huber_loss_and_degenerate_inputs() -> None:
    """Huber loss; an empty block; a frame seen by too few points (dropped); a camera with all
    intrinsics fixed; NaN observations ignored."""
    from pixart_cli.solver import ObsBlock

    prob, truth = lab_problem(40, seed=18)
    prob.loss = "huber"
    prob.cameras[2].fixed[:] = True
    prob.cameras[2].values = truth.values[2].copy()
    b0 = prob.blocks[0]
    prob.blocks.append(ObsBlock(3, b0.chain, 0, np.zeros(0, dtype=int), np.zeros(0, dtype=int),
                                np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0)))
    # frame 0: keep a single observation in all blocks (fewer than 3 points: not usable)
    for b in prob.blocks:
        m = b.frame == 0
        first = np.flatnonzero(m)[:1] if b is prob.blocks[0] else np.zeros(0, dtype=int)
        keep = ~m
        keep[first] = True
        b.frame, b.point, b.X, b.uv, b.sigma = b.frame[keep], b.point[keep], b.X[keep], b.uv[keep], b.sigma[keep]
    prob.blocks[1].uv = prob.blocks[1].uv.copy()
    prob.blocks[1].uv[3] = np.nan
    sol = solve(prob)
    assert sol.success
    assert sol.extra["dropped_frames"] == {"board": [0]}
    assert not any(n.startswith("cam02.") for n in sol.param_names)
    assert not sol.valid[1][3] and np.all(sol.residuals[1][3] == 0)
    assert_within_sigma(z_scores(prob, truth, sol))


def test_bad_problem_structure_raises() -> None:
    prob, _ = lab_problem(10, seed=19)
    prob.blocks[0].chain = [Link("pose", 0, False)]
    with pytest.raises(ValueError, match="exactly one sequence"):
        solve(prob)


def _cost_along(lay, st, active, x: np.ndarray) -> float:
    K, d = lay.seq_nfree[0], lay.seq_dof[0]
    new = lay.retract(st, x[:lay.n_global], [x[lay.n_global:].reshape(K, d)])
    return _evaluate(lay, new, active, jac=False).cost


@pytest.mark.parametrize("loss", ["linear", "huber", "cauchy"])
def test_gradient_matches_cost_finite_differences(loss: str) -> None:
    """g = J^T W r with IRLS weights rho'(s^2) is the exact gradient of the robust cost."""
    prob, _ = lab_problem(12, seed=20, outlier_fraction=0.1)
    prob.loss = loss
    prob.loss_scale = 2.0
    lay = Layout(prob)
    st = lay.initial_state()
    active = [b.used for b in lay.blocks]
    ev = _evaluate(lay, st, active)
    ne = assemble(lay, ev.blocks, point_weights(prob, ev, active), ev.prior)
    K, d = lay.seq_nfree[0], lay.seq_dof[0]
    rng = np.random.default_rng(0)
    for _ in range(12):
        v = rng.normal(size=lay.n_global + K * d)
        v /= np.linalg.norm(v)
        h = 1e-6
        num = (_cost_along(lay, st, active, h * v) - _cost_along(lay, st, active, -h * v)) / (2 * h)
        ana = float(np.concatenate(ne.gradient_parts()) @ v)
        # cost ~1e6 here: rounding eps * cost / h ~ 1e-4 absolute; directional derivatives ~1e5
        assert np.isclose(num, ana, rtol=1e-5, atol=1e-3), (num, ana)


def test_covariance_is_the_dense_inverse_block() -> None:
    """Cov = sigma2 * (H^-1)_gg of the full (global + board) information matrix at the solution."""
    prob, _ = lab_problem(20, seed=21)
    sol = solve(prob, SolveOptions(outlier_rejection=False))
    lay = Layout(prob)
    st = lay.initial_state()                     # the problem now holds the solution
    active = [b.used for b in lay.blocks]
    ev = _evaluate(lay, st, active)
    ne = assemble(lay, ev.blocks, point_weights(prob, ev, active), ev.prior)
    H, _ = ne.to_dense()
    F = lay.n_global
    dense = np.linalg.inv(H)[:F, :F] * sol.sigma2
    m = 2 * ev.n_valid
    n = F + lay.n_board
    assert np.isclose(sol.sigma2, 2 * sol.final_cost / (m - n))
    # compared in correlation units (entries / sqrt(var_i var_j)) so that pixel and radian entries
    # weigh alike; H has condition ~1e12, inv in double precision keeps ~1e-6 there
    sd = np.sqrt(np.diag(dense))
    assert np.abs((sol.covariance - dense) / np.outer(sd, sd)).max() < 1e-6


def test_sixteen_camera_grid() -> None:
    """A 4x4 grid (16 cameras, 600 presses, ~10k points): converges to the truth within its
    sigmas; the Schur pairs cover only cameras that share presses."""
    prob, truth = lab_problem(600, seed=23, n_side=4, spacing=0.8)
    sol = solve(prob, SolveOptions(outlier_rejection=False))
    assert sol.success
    z = z_scores(prob, truth, sol)
    assert len(z) == 16 * 5 + 15 * 6
    # ~170 z-scores: the pooled checks of the honesty test apply
    assert 0.75 < float(np.sqrt(np.mean(z**2))) < 1.33
    assert np.mean(np.abs(z) < 3) >= 0.95
    lay = Layout(prob)
    vw = lay.views[0]
    shared = {(int(a), int(b)) for a, b in zip(vw.block[vw.pa], vw.block[vw.pb], strict=True)}
    shared |= {(b, b) for b in vw.blocks}
    assert len(shared) < 16 * 17 // 2              # far cameras share no press


def test_progress_callback_old_and_new_forms() -> None:
    """``SolveOptions.progress`` of the original form (iteration, cost) still gets two numbers; a
    callback taking ``step`` and ``damping`` also gets the step norm and the LM damping, for the
    same accepted steps. The last reported cost is the final cost; the steps shrink to nothing."""
    import copy

    prob, _ = lab_problem(40, seed=21)
    old: list[tuple] = []
    new: list[tuple] = []

    def two(iteration, cost):
        old.append((iteration, cost))

    def four(iteration, cost, step=None, damping=None):
        new.append((iteration, cost, step, damping))

    a = solve(copy.deepcopy(prob), SolveOptions(outlier_rejection=False, compute_covariance=False,
                                                progress=two))
    b = solve(copy.deepcopy(prob), SolveOptions(outlier_rejection=False, compute_covariance=False,
                                                progress=four))
    assert len(old) == a.iterations == len(new) == b.iterations > 2
    assert [o[:2] for o in old] == [n[:2] for n in new]
    assert [n[0] for n in new] == list(range(1, len(new) + 1))
    assert new[-1][1] == b.final_cost
    steps = np.array([n[2] for n in new])
    assert np.all(steps > 0) and steps[-1] < 1e-3 * steps[0]
    assert all(n[3] > 0 for n in new)


def test_per_view_and_per_observation_assembly_agree() -> None:
    """The normal equations formed per view (padded view rows, one batched product) equal those
    summed per observation by sparse matrices (the path used when views are too unequal to pad),
    to rounding: the same dense matrix, gradient and damped step."""
    prob, _ = lab_problem(60, seed=3)
    lay = Layout(prob)
    st = lay.initial_state()
    used = [b.used.copy() for b in lay.blocks]
    ev = _evaluate(lay, st, used)
    w = point_weights(prob, ev, used)
    assert all(g.view_rows is not None for g in lay.groups)
    a = assemble(lay, ev.blocks, w, ev.prior, ev.groups)
    for g in lay.groups:
        g.view_rows = None
    b = assemble(lay, ev.blocks, w, ev.prior, ev.groups)
    Ha, ga = a.to_dense()
    Hb, gb = b.to_dense()
    assert np.abs(Ha - Hb).max() <= 1e-12 * np.abs(Ha).max()
    assert np.abs(ga - gb).max() <= 1e-12 * np.abs(ga).max()
    ha, hb = a.solve(1e-3, None)[0], b.solve(1e-3, None)[0]
    assert np.abs(ha - hb).max() <= 1e-9 * np.abs(ha).max()


@pytest.mark.parametrize("loss", ["linear", "cauchy"])
def test_a_resumed_solve_takes_the_steps_of_one_longer_solve(loss: str) -> None:
    """A solve stopped after k iterations and gone on with its damping state (Solution.extra
    ["lm_state"] as SolveOptions.resume) for m more ends, to the bit, where one solve of k + m
    iterations ends; gone on without that state, it ends elsewhere (LM's damping restarts)."""
    import copy

    prob, _ = lab_problem(40, seed=4, perturb=3.0)
    prob.loss = loss
    whole = solve(copy.deepcopy(prob), SolveOptions(max_iterations=6, outlier_rejection=False,
                                                    compute_covariance=False))
    assert whole.status == "max_iterations"
    first = solve(copy.deepcopy(prob), SolveOptions(max_iterations=2, outlier_rejection=False,
                                                    compute_covariance=False))
    lam, nu, small = first.extra["lm_state"]
    assert lam > 0 and nu >= 2.0 and small >= 0
    restart = copy.deepcopy(first.problem)
    went_on = solve(first.problem, SolveOptions(max_iterations=4, outlier_rejection=False,
                                                compute_covariance=False, resume=(lam, nu, small)))
    assert went_on.final_cost == whole.final_cost
    for a, b in zip(went_on.problem.cameras, whole.problem.cameras, strict=True):
        np.testing.assert_array_equal(a.values, b.values)
    for a, b in zip(went_on.problem.poses, whole.problem.poses, strict=True):
        np.testing.assert_array_equal(a.T, b.T)
    for a, b in zip(went_on.problem.sequences, whole.problem.sequences, strict=True):
        np.testing.assert_array_equal(a.T, b.T)   # the board poses too
    fresh = solve(restart, SolveOptions(max_iterations=4, outlier_rejection=False,
                                        compute_covariance=False))
    assert fresh.final_cost != whole.final_cost


def test_resume_refuses_outlier_rejection() -> None:
    """The rejection rounds are no prefix of a longer solve: resuming with them is refused."""
    prob, _ = lab_problem(10, seed=4)
    with pytest.raises(ValueError, match="resume"):
        solve(prob, SolveOptions(resume=(1e-3, 2.0, 0)))
