"""Corner refinement sized to the board (solve/images.py, issue 15): on a rendered fisheye
checkerboard whose squares are 6-14 px, the fixed 11x11 cornerSubPix window (a 23-pixel window)
pulls good corners up to 9 px off; the window sized from the detected squares keeps every corner
within 0.3 px of its true projection (measured 0.21 px; 0.3 leaves room for the
anti-aliased rendering's own bias at strongly foreshortened corners)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pixart_cli import cameras, geometry
from pixart_cli.solve.images import MAX_HALF, detect, window_half_sizes

W, H = 640, 480
VALUES = np.array([0.6, 1.05, 240.0, 240.0, 321.0, 238.0])   # EUCM fisheye at 640x480
ROWS, COLS, SQ = 6, 8, 0.03


def render(T_cam_board: np.ndarray, ss: int = 3) -> np.ndarray:
    """Grey-level image of the board (one square of margin around the inner corners), ``ss`` x ``ss``
    supersampled: each sample's ray meets the board plane; dark or light by the square's parity."""
    m = cameras.get("eucm")
    R, t = T_cam_board[:3, :3], T_cam_board[:3, 3]
    n = R[:, 2]
    vv, uu = np.mgrid[0:H, 0:W]
    img = np.zeros((H, W))
    for du in (np.arange(ss) + 0.5) / ss - 0.5:
        for dv in (np.arange(ss) + 0.5) / ss - 0.5:
            rays, ok = m.unproject(VALUES, np.c_[(uu + du).ravel(), (vv + dv).ravel()])
            den = rays @ n
            s = np.where(np.abs(den) > 1e-9, (n @ t) / np.where(np.abs(den) > 1e-9, den, 1.0), -1.0)
            B = (rays * s[:, None] - t) @ R
            i, j = np.floor(B[:, 0] / SQ) + 1, np.floor(B[:, 1] / SQ) + 1
            inside = ok & (s > 0) & (i >= 0) & (i <= COLS) & (j >= 0) & (j <= ROWS)
            img += np.where(inside, np.where((i + j) % 2 == 0, 0.1, 0.9), 0.5).reshape(H, W)
    return img / ss ** 2


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    import cv2

    rng = np.random.default_rng(4)
    i, j = np.mgrid[0:ROWS, 0:COLS]
    X = np.stack([j.ravel() * SQ, i.ravel() * SQ, np.zeros(ROWS * COLS)], 1)
    T = np.eye(4)
    T[:3, :3] = geometry.rotvec_to_matrix([0.35, -0.25, 0.1])
    T[:3, 3] = np.array([0.0, 0.0, 0.6]) - T[:3, :3] @ X.mean(axis=0)
    uv, ok = cameras.get("eucm").project(VALUES, geometry.transform(T, X))
    assert ok.all()
    img = np.clip(render(T) * 255 + rng.normal(0, 2, (H, W)), 0, 255).astype(np.uint8)
    path = tmp_path_factory.mktemp("render") / "board.png"
    cv2.imwrite(str(path), img)
    return path, uv


def _matched(c: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Errors (N,) px after matching OpenCV's corner order (it may start at either end)."""
    e = np.linalg.norm(c - uv, axis=1)
    e_rev = np.linalg.norm(c - uv[::-1], axis=1)
    return e if e.mean() < e_rev.mean() else e_rev


def test_sized_window_keeps_corners_on_small_squares(scene: tuple[Path, np.ndarray]) -> None:
    import cv2

    path, uv = scene
    c, size = detect(path, ROWS, COLS)
    assert c is not None and size == (W, H)
    err = _matched(c, uv)
    assert err.max() < 0.3
    # the squares are small here, and the former fixed window fails on them (what makes this a test)
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    found, rough = cv2.findChessboardCorners(img, (COLS, ROWS))
    assert found
    win = window_half_sizes(rough.reshape(-1, 2).astype(float), ROWS, COLS)
    assert win.max() < MAX_HALF
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)
    fixed = cv2.cornerSubPix(img, rough, (11, 11), (-1, -1), crit).reshape(-1, 2)
    assert _matched(fixed.astype(float), uv).max() > 1.0


def test_window_sizes() -> None:
    """floor(s/2) - 1 from the nearest grid neighbour, clipped to [2, 11]."""
    g = np.stack(np.meshgrid(np.arange(4) * 9.0, np.arange(3) * 40.0), axis=-1).reshape(-1, 2)
    assert set(window_half_sizes(g, 3, 4)) == {3}          # 9 px squares: 3 (a 7-pixel window)
    g = np.stack(np.meshgrid(np.arange(4) * 60.0, np.arange(3) * 60.0), axis=-1).reshape(-1, 2)
    assert set(window_half_sizes(g, 3, 4)) == {MAX_HALF}   # large squares: the former 11
    g = np.stack(np.meshgrid(np.arange(4) * 3.0, np.arange(3) * 3.0), axis=-1).reshape(-1, 2)
    assert set(window_half_sizes(g, 3, 4)) == {2}
