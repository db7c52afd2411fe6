"""Relative (gauge-free) camera pose uncertainty and cross-validation's predicted disagreement.

The lab rig's pose priors (0.1 m, 0.2 rad) anchor the reference frame only loosely: absolute
position sigmas are ~60 mm, almost all of it the frame's own uncertainty. The relative sigmas
(solve/relative.py) remove the common rigid motion and must be honest against the truth after the
same rigid alignment.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pixart_cli import geometry
from pixart_cli.solve.relative import FLOOR4, RIGID6, residual_map, rigid_basis, rigid_fit
from tests.test_solve_synthetic import lab_rig, make_sets, true_poses


def _poses(n: int, seed: int) -> np.ndarray:
    """(n, 4, 4) ceiling-like camera poses over a 2 x 2 m area."""
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.from_rotvec(np.c_[np.full(n, np.pi), rng.normal(0, 0.1, (n, 2))]).as_matrix()
    T[:, :3, 3] = np.c_[rng.uniform(0, 2, (n, 2)), rng.uniform(2.5, 2.8, n)]
    return T


def _perturb(T: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Left perturbation [dt, dr] per pose (reference axes): t + dt, Exp(dr) R."""
    out = T.copy()
    for i in range(len(T)):
        out[i, :3, :3] = geometry.rotvec_to_matrix(e[6 * i + 3:6 * i + 6]) @ T[i, :3, :3]
        out[i, :3, 3] = T[i, :3, 3] + e[6 * i:6 * i + 3]
    return out


def _aligned_errors(est: np.ndarray, truth: np.ndarray, ell: float,
                    removed: tuple[str, ...] = RIGID6) -> np.ndarray:
    """(6N,) [dt, dr] of ``est`` relative to ``truth`` after the metric's rigid alignment."""
    G = rigid_fit(truth[:, :3, 3], truth[:, :3, :3], est[:, :3, 3], est[:, :3, :3], ell, removed)
    out = []
    for Te, Tt in zip(est, truth, strict=True):
        A = G @ Tt
        out += [*(Te[:3, 3] - A[:3, 3]), *Rotation.from_matrix(Te[:3, :3] @ A[:3, :3].T).as_rotvec()]
    return np.asarray(out)


@pytest.mark.parametrize("removed", [RIGID6, FLOOR4])
def test_rigid_fit_is_the_alignment_that_residual_map_linearises(removed: tuple[str, ...]) -> None:
    """A rigid motion (of the removed kind) is removed exactly; small pose errors map to I - P."""
    truth = _poses(5, 1)
    p = truth[:, :3, 3]
    ell = 0.8
    Q = residual_map(p, removed, ell)
    assert np.abs(Q @ rigid_basis(p, removed)).max() < 1e-10      # P reproduces rigid motions
    assert np.allclose(Q @ Q, Q, atol=1e-10)                       # a projection
    G = np.eye(4)
    G[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 0.3] if removed == FLOOR4 else [0.1, -0.2, 0.3]).as_matrix()
    G[:3, 3] = [0.5, -0.4, 0.2]
    moved = np.einsum("ij,njk->nik", G, truth)
    assert np.abs(_aligned_errors(moved, truth, ell, removed)).max() < 1e-9
    e = np.random.default_rng(2).normal(0, 1e-4, 6 * len(truth))  # 0.1 mm / 0.1 mrad errors
    got = _aligned_errors(_perturb(moved, e), moved, ell, removed)
    # what is left after the nonlinear fit is (I - P) e to second order (1e-8 of 1e-4 errors)
    Qm = residual_map(moved[:, :3, 3], removed, ell)
    assert np.abs(got - Qm @ e).max() < 1e-7


def test_frame_part_is_removed_whatever_its_size() -> None:
    """Sigma = (shape) + J C_g J^T (frame): the relative covariance does not depend on C_g."""
    T = _poses(4, 3)
    p = T[:, :3, 3]
    rng = np.random.default_rng(4)
    D = np.diag(rng.uniform(0.5e-6, 2e-6, 24))
    J = rigid_basis(p)
    A = rng.normal(size=(6, 6))
    Cg = A @ A.T * 1e-3                   # frame sigmas of ~5 cm / 50 mrad
    Q = residual_map(p)
    full, shape = Q @ (D + J @ Cg @ J.T) @ Q.T, Q @ D @ Q.T
    assert np.allclose(full, shape, atol=1e-12)
    assert np.all(np.diag(shape) < np.diag(D + J @ Cg @ J.T))


def _solve(tmp: Path, seed: int, presses: int, **kw: Any) -> tuple[Any, list[np.ndarray]]:
    from pixart_cli.job.stage import build
    from pixart_cli.solve.stage import run

    rig = lab_rig()
    poses = true_poses(rig, seed)
    sets, _ = make_sets(rig, poses, presses=presses, tilted=0.6, seed=seed)
    job, files = build(rig, sets)
    d = tmp / f"s{seed}"
    d.mkdir()
    for name, content in files.items():
        (d / name).write_text(json.dumps(content))
    return run(job, d, **kw), poses


def _frame_part(cams: list[Any], sigma2: float) -> list[np.ndarray]:
    """The frame's part of each camera's absolute covariance, computed independently from the
    rig's pose priors (0.1 m, 0.2 rad): a rigid motion of the whole scene changes no reprojection,
    so only the priors fix it; information sum_i J_i^T W_i J_i, J_i = [[I, -[p_i]x], [0, I]]."""
    H = np.zeros((6, 6))
    Js = []
    for c in cams:
        x, y, z = np.asarray(c.T_ref_cam)[:3, 3]
        J = np.eye(6)
        J[:3, 3:] = -np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
        Js.append(J)
        H += J.T @ np.diag([1 / 0.1**2] * 3 + [1 / 0.2**2] * 3) @ J
    SG = np.linalg.inv(H) * sigma2
    return [J @ SG @ J.T for J in Js]


@pytest.mark.slow
def test_relative_sigmas_are_honest_and_smaller_by_the_frame_part(tmp_path: Path) -> None:
    """6 seeds x 4 cameras x 3 axes (72 position and 72 rotation z-scores): error after the
    metric's rigid alignment to the truth / relative sigma has RMS in [0.6, 1.5] and >= 90 % within
    3 sigma (the brief's band; for 72 correlated N(0,1) draws the RMS sits within ~0.8-1.2;
    measured 0.93 / 0.94, 100 %)."""
    zp: list[float] = []
    zr: list[float] = []
    for seed in range(40, 46):
        res, poses = _solve(tmp_path, seed, 80)
        assert res.relative_pose is not None and res.relative_pose.removed == list(RIGID6)
        est = np.array([c.T_ref_cam for c in res.cameras])
        err = _aligned_errors(est, np.asarray(poses), res.relative_pose.length_scale_m)
        frame = _frame_part(res.cameras, res.extra["sigma2"])
        for i, c in enumerate(res.cameras):
            rel = np.r_[c.relative_position_sigma_m, c.relative_rotation_sigma_rad]
            ab = np.r_[c.position_sigma_m, c.rotation_sigma_rad]
            assert np.allclose(np.sqrt(np.diag(c.relative_pose_covariance)), rel)
            # the frame floats by ~5 cm: relative sigmas of a few mm, well below the absolute ones
            assert np.all(rel[:3] < 0.2 * ab[:3]) and np.all(rel < ab)
            # smaller BY the frame part: abs^2 - frame = rel^2 along x and y (measured within 1 %;
            # z and the rotations depend on which gauge each definition picks, so not compared)
            left = np.sqrt(np.diag(c.pose_covariance)[:2] - np.diag(frame[i])[:2])
            assert np.allclose(left, rel[:2], rtol=0.1)
            zp += list(err[6 * i:6 * i + 3] / rel[:3])
            zr += list(err[6 * i + 3:6 * i + 6] / rel[3:])
    for z in (np.asarray(zp), np.asarray(zr)):
        assert 0.6 < float(np.sqrt(np.mean(z ** 2))) < 1.5
        assert float(np.mean(np.abs(z) < 3)) >= 0.9


@pytest.mark.slow
def test_cross_validation_predicts_its_own_disagreement(tmp_path: Path) -> None:
    """Measured / predicted disagreement of the two halves, pooled over 8 seeds x 4 cameras.

    Positions: ~6 independent relative directions per seed (3N - 6 for N = 4; the rest are
    removed by the alignment), ~48 in all, so sqrt(chi2_48 / 48) lies in 0.75-1.25 at 99 %; band
    [0.6, 1.5]. Projections are dominated by one rig-wide focal / scale mode, ~1-2 dof per seed:
    sqrt(chi2_8 / 8) lies in 0.4-1.6 at 99 %; band [0.35, 1.8]. Sigmas wrong by a factor 2 fail
    the position band. Measured on 16 other seeds: 0.99 and 0.97."""
    mp: list[float] = []
    pp: list[float] = []
    mj: list[float] = []
    pj: list[float] = []
    for seed in range(60, 68):
        res, _ = _solve(tmp_path, seed, 100, cross_validate=True)
        cv = res.cross_validation
        assert cv is not None and cv["position_ratio"] is not None and cv["projection_ratio"] is not None
        assert "relative pose covariance" in cv["alignment"]
        for c in cv["cameras"]:
            assert c["position_difference_predicted_mm"] > 0 and c["projection_predicted_rms_px"] > 0
            assert c["position_ratio"] == pytest.approx(
                c["position_difference_mm"] / c["position_difference_predicted_mm"], rel=1e-2)
            mp.append(c["position_difference_mm"])
            pp.append(c["position_difference_predicted_mm"])
            mj.append(c["projection_rms_px"])
            pj.append(c["projection_predicted_rms_px"])
    pos = float(np.sqrt(np.sum(np.square(mp)) / np.sum(np.square(pp))))
    proj = float(np.sqrt(np.sum(np.square(mj)) / np.sum(np.square(pj))))
    assert 0.6 < pos < 1.5, pos
    assert 0.35 < proj < 1.8, proj


@pytest.mark.slow
def test_floor_anchored_frame_removes_x_y_z_yaw_only(tmp_path: Path) -> None:
    """Flat board poses at a known height (``pixart job --floor``) fix roll and pitch of the frame:
    only x, y, z and yaw are removed, so the relative roll / pitch sigmas equal the absolute ones,
    and the relative errors after a 4-DoF alignment to the truth are honest (5 seeds x 4 cameras
    x 6 components = 120 z-scores; measured RMS 1.11, 100 % within 3 sigma)."""
    from pixart_cli.job.stage import build
    from pixart_cli.models.rig import Rig
    from pixart_cli.solve.stage import run
    from tests.test_solve_synthetic import TRUE_INTRINSICS

    z: list[float] = []
    for seed in range(70, 75):
        data = lab_rig().model_dump()
        for c in data["cameras"]:    # bench intrinsics: flat boards alone cannot give the focal length
            c["values"], c["fixed"] = list(TRUE_INTRINSICS), ["alpha", "beta", "fu", "fv", "u0", "v0"]
        rig = Rig.model_validate(data)
        poses = true_poses(rig, seed)
        sets, _ = make_sets(rig, poses, presses=60, tilted=0.0, seed=seed)
        job, files = build(rig, sets, floor=True)
        d = tmp_path / f"f{seed}"
        d.mkdir()
        for name, content in files.items():
            (d / name).write_text(json.dumps(content))
        res = run(job, d)
        assert res.relative_pose is not None and res.relative_pose.removed == list(FLOOR4)
        est = np.array([c.T_ref_cam for c in res.cameras])
        err = _aligned_errors(est, np.asarray(poses), res.relative_pose.length_scale_m, FLOOR4)
        for i, c in enumerate(res.cameras):
            rel = np.r_[c.relative_position_sigma_m, c.relative_rotation_sigma_rad]
            ab = np.r_[c.position_sigma_m, c.rotation_sigma_rad]
            assert np.all(rel[:2] < 0.1 * ab[:2]) and rel[5] < 0.1 * ab[5]    # x, y, yaw float
            assert np.allclose(rel[3:5], ab[3:5], rtol=0.05)                   # roll, pitch do not
            z += list(err[6 * i:6 * i + 6] / rel)
    za = np.asarray(z)
    assert 0.6 < float(np.sqrt(np.mean(za ** 2))) < 1.5
    assert float(np.mean(np.abs(za) < 3)) >= 0.9
