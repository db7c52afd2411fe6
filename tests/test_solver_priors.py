"""Pose and intrinsic priors evaluated in one batch (residuals.evaluate_priors on
Layout.priors): residuals equal the documented formulas pose by pose, in the documented order,
and the Jacobian equals central differences, with several poses, missing sigmas and visgeom's
rotation weight on one of them."""

from __future__ import annotations

import numpy as np

from pixart_cli.geometry import matrix_to_rotvec, rotvec_to_matrix
from pixart_cli.solver.layout import Layout
from pixart_cli.solver.residuals import evaluate_priors
from pixart_cli.testing.synthetic import lab_problem


def _with_priors(seed: int = 2):
    prob, _ = lab_problem(12, seed=seed, n_side=2, spacing=1.0)
    rng = np.random.default_rng(seed)
    for i, q in enumerate(prob.poses):
        if q.constant:
            continue
        Tp = q.T.copy()
        Tp[:3, 3] += rng.normal(0, 0.02, 3)
        Tp[:3, :3] = rotvec_to_matrix(rng.normal(0, 0.05, 3)) @ Tp[:3, :3]
        q.prior_T = Tp
        q.prior_sigma_m = np.array([0.01, np.inf, 0.02]) if i % 2 else np.full(3, 0.015)
        q.prior_sigma_rad = np.array([0.01, 0.02, np.nan]) if i % 2 else np.full(3, np.inf)
        if i == 2:
            q.prior_sigma_rad = np.array([0.01, 0.02, 0.03])
            q.prior_rot_weight = np.eye(3) + rng.normal(0, 0.1, (3, 3))
    c = prob.cameras[1]
    c.prior_mean = np.asarray(c.values) + rng.normal(0, 2, len(c.values))
    c.prior_sigma = np.where(np.arange(len(c.values)) % 2 == 0, 3.0, np.inf)
    return prob


def _expected(prob, lay, st) -> np.ndarray:
    out: list[float] = []
    for c, cam in enumerate(prob.cameras):
        if cam.prior_mean is None:
            continue
        for j in lay.cam_free[c]:
            if np.isfinite(cam.prior_sigma[j]):
                out.append((st.values[c][j] - cam.prior_mean[j]) / cam.prior_sigma[j])
    for i, q in enumerate(prob.poses):
        if q.constant or q.prior_T is None:
            continue
        T, Tp = st.T[i], q.prior_T
        for k in range(3):
            if np.isfinite(q.prior_sigma_m[k]):
                out.append((T[k, 3] - Tp[k, 3]) / q.prior_sigma_m[k])
        phi = matrix_to_rotvec(Tp[:3, :3].T @ T[:3, :3])
        if q.prior_rot_weight is not None:
            phi = q.prior_rot_weight @ Tp[:3, :3] @ phi
        for k in range(3):
            if np.isfinite(q.prior_sigma_rad[k]):
                out.append(phi[k] / q.prior_sigma_rad[k])
    return np.array(out)


def test_prior_residuals_and_jacobian() -> None:
    prob = _with_priors()
    lay = Layout(prob)
    st = lay.initial_state()
    rng = np.random.default_rng(5)
    for i in range(len(st.T)):            # away from the start so that every residual is non-zero
        st.T[i][:3, :3] = rotvec_to_matrix(rng.normal(0, 0.05, 3)) @ st.T[i][:3, :3]
    pe = evaluate_priors(lay, st)
    want = _expected(prob, lay, st)
    assert len(pe.r) == len(want) > 10
    assert np.allclose(pe.r, want, rtol=1e-12, atol=1e-12)
    assert pe.J is not None
    h = 1e-6
    for col in range(lay.n_global):
        dg = np.zeros(lay.n_global)
        dg[col] = h
        num = (evaluate_priors(lay, lay.retract(st, dg, [None]), False).r
               - evaluate_priors(lay, lay.retract(st, -dg, [None]), False).r) / (2 * h)
        assert np.allclose(num, pe.J[:, col], atol=1e-6 * max(1.0, np.abs(pe.J[:, col]).max()))
