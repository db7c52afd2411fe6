"""Batched planar PnP (pixart_cli/pnp.py) against OpenCV's IPPE, one view at a time, and against the
truth of noiseless views."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pixart_cli import geometry, pnp

LAB_BOARD = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.2, 0.15, 0.0], [0.03, 0.12, 0.0]])


def _views(n_views: int, board: np.ndarray, noise: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Random poses 1.5-3 m in front, tilted up to ~60 deg, and the board's normalised image points
    (noise in normalised units: 0.2 px at a 1,200 px focal length is 1.7e-4)."""
    rng = np.random.default_rng(seed)
    rv = rng.normal(size=(n_views, 3)) * 0.5
    t = np.c_[rng.uniform(-1, 1, (n_views, 2)), rng.uniform(1.5, 3.0, n_views)]
    T = geometry.rt_to_T(np.c_[t, rv])
    Y = np.einsum("nij,kj->nki", T[:, :3, :3], board) + T[:, None, :3, 3]
    x = Y[..., :2] / Y[..., 2:3] + rng.normal(size=(n_views, len(board), 2)) * noise
    return T, x


@pytest.mark.parametrize("board", [LAB_BOARD, np.c_[np.random.default_rng(5).uniform(-0.3, 0.3, (7, 2)), np.zeros(7)]],
                         ids=["lab-4", "random-7"])
def test_same_poses_as_opencv(board: np.ndarray) -> None:
    """Both poses, in the same order, as cv2.solvePnPGeneric(SOLVEPNP_IPPE) on every view: for 4 points
    the homography is exact and both compute the same algebra, so they agree to rounding (1e-9 rad
    and 1e-9 m, against a pose noise of ~1e-3 at 0.2 px); for 7 points the homographies are fitted
    by different least squares (OpenCV: Harker and O'Leary's; here DLT), so they agree to a small
    fraction of the pose noise."""
    _, x = _views(400, board, 1.7e-4, seed=3)
    T, err = pnp.ippe(np.broadcast_to(board, (len(x),) + board.shape), x)
    tol_r, tol_t = (1e-9, 1e-9) if len(board) == 4 else (2e-4, 2e-4)
    for i in range(len(x)):
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(board, x[i].reshape(-1, 1, 2), np.eye(3), None,
                                                    flags=cv2.SOLVEPNP_IPPE)
        assert n == 2
        for k in range(2):
            Tc = geometry.rt_to_T(np.r_[tvecs[k].ravel(), rvecs[k].ravel()])
            assert np.linalg.norm(geometry.matrix_to_rotvec(Tc[:3, :3].T @ T[i, k, :3, :3])) < tol_r
            assert np.linalg.norm(Tc[:3, 3] - T[i, k, :3, 3]) < tol_t
        assert err[i, 0] <= err[i, 1]


def test_noiseless_views_give_the_truth() -> None:
    """Without noise the first pose is the true one to rounding, its error ~0, and both are rotations."""
    truth, x = _views(200, LAB_BOARD, 0.0, seed=7)
    T, err = pnp.ippe(np.broadcast_to(LAB_BOARD, (len(x), 4, 3)), x)
    assert np.max(np.abs(T[:, 0] - truth)) < 1e-9
    assert np.max(err[:, 0]) < 1e-12
    R = T[:, :, :3, :3]
    assert np.allclose(np.einsum("nski,nskj->nsij", R, R), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0, atol=1e-12)


def test_degenerate_board_is_not_a_pose() -> None:
    """Collinear points have no planar pose: the result is not finite (callers drop it), next to a good
    view in the same stack that is unaffected."""
    _, x = _views(2, LAB_BOARD, 0.0, seed=9)
    line = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.0, 0.0], [0.3, 0.0, 0.0]])
    Xs = np.stack([LAB_BOARD, line])
    xs = np.stack([x[0], x[1]])
    T, err = pnp.ippe(Xs, xs)
    assert np.all(np.isfinite(T[0])) and err[0, 0] < 1e-12
    assert not np.isfinite(err[1]).all() or not np.all(np.isfinite(T[1]))


def test_too_few_points_is_an_error() -> None:
    with pytest.raises(ValueError, match="n>=4"):
        pnp.ippe(np.zeros((1, 3, 3)), np.zeros((1, 3, 2)))


def _three_point_views(n_views: int, noise: float, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Views of 3 of the lab board's 4 LEDs (a partial press): true poses, points, normalised pixels."""
    rng = np.random.default_rng(seed)
    T, _ = _views(n_views, LAB_BOARD, 0.0, seed)
    idx = np.array([[0, 1, 2], [1, 2, 3], [0, 2, 3], [0, 1, 3]])[rng.integers(0, 4, n_views)]
    X = LAB_BOARD[idx]
    Y = np.einsum("nij,nkj->nki", T[:, :3, :3], X) + T[:, None, :3, 3]
    x = Y[..., :2] / Y[..., 2:3] + rng.normal(size=(n_views, 3, 2)) * noise
    return T, X, x


def test_p3p_gives_the_solutions_of_opencv() -> None:
    """Every solution of cv2.solveP3P (SOLVEPNP_P3P) on each noisy view, and no other: both solve the
    same exact equations (the noise, 0.1 px, only moves the solutions), so every pose of ours fits its
    3 points exactly (1e-9 normalised, 1e-6 px) and equals one of OpenCV's to 1e-6 (near a double root
    the pose is ill-conditioned: one view of 300 agrees to 3e-8 only, both fitting to 4e-8 px)."""
    _, X, x = _three_point_views(300, 8e-5, seed=11)
    T, ok = pnp.p3p(X, np.concatenate([x, np.ones((len(x), 3, 1))], axis=2))
    n_total = 0
    for i in range(len(x)):
        n, rvecs, tvecs = cv2.solveP3P(X[i], x[i].reshape(-1, 1, 2), np.eye(3), None, flags=cv2.SOLVEPNP_P3P)
        theirs = [geometry.rt_to_T(np.r_[t.ravel(), r.ravel()]) for r, t in zip(rvecs[:n], tvecs[:n], strict=True)]
        ours = [T[i, k] for k in range(4) if ok[i, k]]
        assert len(ours) == len(theirs), i
        for C in theirs:
            assert min(np.max(np.abs(C - M)) for M in ours) < 1e-6
        for M in ours:
            Y = X[i] @ M[:3, :3].T + M[:3, 3]
            assert np.max(np.abs(Y[:, :2] / Y[:, 2:3] - x[i])) < 1e-9
        n_total += len(ours)
    assert n_total > len(x)   # most views have two or more solutions


def test_p3p_noiseless_views_include_the_truth() -> None:
    truth, X, x = _three_point_views(200, 0.0, seed=12)
    T, ok = pnp.p3p(X, np.concatenate([x, np.ones((len(x), 3, 1))], axis=2) * 3.0)   # any ray length
    err = np.where(ok, np.max(np.abs(T - truth[:, None]), axis=(2, 3)), np.inf).min(axis=1)
    assert np.max(err) < 1e-9
    R = T[ok][:, :3, :3]
    assert np.allclose(np.einsum("nki,nkj->nij", R, R), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0, atol=1e-12)
    assert np.all(np.isnan(T[~ok]))


def test_p3p_collinear_points_have_no_pose() -> None:
    _, X, x = _three_point_views(2, 0.0, seed=13)
    X[1] = [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.0, 0.0]]
    x[1] = [[0.0, 0.0], [0.05, 0.0], [0.1, 0.0]]
    T, ok = pnp.p3p(X, np.concatenate([x, np.ones((2, 3, 1))], axis=2))
    assert ok[0].any() and not ok[1].any()
