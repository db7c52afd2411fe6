"""``images`` blocks: checkerboard corners detected with OpenCV (in place of visgeom's detector).

``findChessboardCorners(gray, (cols, rows))`` then ``cornerSubPix`` (criteria EPS+MAX_ITER 30 /
0.01) with a window sized to the board where each corner is: half-size ``w = floor(s/2) - 1``
clipped to [2, 11], ``s`` the distance (px) from the corner to its nearest grid neighbour in the
rough detection, so the (2w+1)-pixel window stays within about one square and never reaches the
next corner (a fixed 11x11 half-size, a 23-pixel window, pulled good corners by up to 11.6 px once
squares were smaller than ~23 px; on rendered fisheye images with 15-25 px squares the sized window
keeps every corner within 0.2 px of the truth where the fixed one let one go 0.42 px off).
visgeom's ``improve_detection`` flag (its own sub-pixel refinement) is not honoured: this refinement
always runs, and a block naming the flag is told so once in the log. Object point ``i*cols + j`` is
at ``(j*size, i*size, 0)``.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pixart_cli.errors import InvalidInput
from pixart_cli.solve.specs import BlockSpec, CamSpec, resolve_path

if TYPE_CHECKING:
    from pixart_cli.models.job import ImagesBlock

log = logging.getLogger(__name__)


def detect(path: Path, rows: int, cols: int) -> tuple[np.ndarray | None, tuple[int, int]]:
    """Corners (rows*cols, 2) px in OpenCV's order (row-major, cols per row), or None; image (w, h)."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InvalidInput(f"{path}: cannot read the image")
    h, w = img.shape[:2]
    found, corners = cv2.findChessboardCorners(img, (cols, rows))
    if not found:
        return None, (w, h)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)
    win = window_half_sizes(corners.reshape(-1, 2).astype(float), rows, cols)
    out = corners.copy()
    for half in np.unique(win):
        sel = np.flatnonzero(win == half)
        out[sel] = cv2.cornerSubPix(img, corners[sel].copy(), (int(half), int(half)), (-1, -1), criteria)
    return out.reshape(-1, 2).astype(float), (w, h)


MAX_HALF = 11   # cornerSubPix's half-size cap (the former fixed 11x11)
MIN_HALF = 2


def window_half_sizes(corners: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """Per corner (rows*cols,) the cornerSubPix half-size: floor(s/2) - 1 clipped to [2, 11], ``s``
    the distance to the nearest row or column neighbour of the rough grid (px)."""
    g = corners.reshape(rows, cols, 2)
    near = np.full((rows, cols), np.inf)
    if cols > 1:
        dx = np.linalg.norm(np.diff(g, axis=1), axis=2)
        near[:, :-1] = np.minimum(near[:, :-1], dx)
        near[:, 1:] = np.minimum(near[:, 1:], dx)
    if rows > 1:
        dy = np.linalg.norm(np.diff(g, axis=0), axis=2)
        near[:-1, :] = np.minimum(near[:-1, :], dy)
        near[1:, :] = np.minimum(near[1:, :], dy)
    half = np.floor(np.where(np.isfinite(near), near, 2 * MAX_HALF + 2) / 2) - 1
    return np.clip(half, MIN_HALF, MAX_HALF).astype(int).ravel()


def object_points(rows: int, cols: int, size: float) -> np.ndarray:
    """(rows*cols, 3) board points: index i*cols + j at (j*size, i*size, 0)."""
    i, j = np.mgrid[0:rows, 0:cols]
    return np.stack([j.ravel() * size, i.ravel() * size, np.zeros(rows * cols)], axis=1)


def images_block(blk: ImagesBlock, index: int, cam: int, cams: list[CamSpec], job_dir: Path,
                 where: str) -> BlockSpec:
    """Detect every image of the block; frame k is ``images.names[k]``; undetected images skipped."""
    obj = blk.object
    if not (obj.rows and obj.cols and obj.size):
        raise InvalidInput(f"{where}.object: an images block needs rows, cols and size")
    X0 = object_points(obj.rows, obj.cols, obj.size)
    flags = blk.parameters if isinstance(blk.parameters, list) else list(blk.parameters)
    if "improve_detection" in flags:
        log.info("%s: visgeom's improve_detection is ignored: corners are always refined with "
                 "cornerSubPix, its window sized to the squares (docs/visgeom.md)", where)
    fr: list[int] = []
    pt: list[int] = []
    uv: list[np.ndarray] = []
    size = None
    files: list[str] = []
    for k, name in enumerate(blk.images.names):
        rel = blk.images.prefix + name
        path = resolve_path(rel, job_dir)
        if path is None:
            raise InvalidInput(f"{where}.images.names[{k}]: {rel}: no such file (looked in {job_dir} "
                               "and the working directory)")
        files.append(str(path))
        corners, size = detect(path, obj.rows, obj.cols)
        if corners is None:
            log.warning("%s: no %dx%d checkerboard found in %s: image skipped", where, obj.rows,
                        obj.cols, path)
            continue
        n = len(corners)
        fr.extend([k] * n)
        pt.extend(range(n))
        uv.append(corners)
    if size is not None and cams[cam].width is None:
        cams[cam].width, cams[cam].height = size
    pidx = np.array(pt, dtype=np.int64)
    return BlockSpec(index, cam, [], "", np.array(fr, dtype=np.int64), pidx, X0[pidx],
                     np.concatenate(uv) if uv else np.zeros((0, 2)), np.ones(len(pidx)), len(X0),
                     list(blk.images.names), files)
