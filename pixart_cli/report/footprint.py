"""Where each camera sees the board plane: image outlines unprojected onto ``z = height_m``.

Frames: the reference frame (x, y on the floor, z up, m); a camera's pose ``T_ref_cam``. A pixel's ray
``d_ref = R_ref_cam ray_cam`` from the camera centre ``c`` meets the plane at ``c + s d_ref`` with
``s = (h - c_z) / d_z > 0``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pixart_cli import cameras

if TYPE_CHECKING:
    from pixart_cli.models.result import Result, ResultCamera

log = logging.getLogger(__name__)

DEFAULT_BOARD_HEIGHT_M = 0.45
"""Height of the board on the robot's top plate (REFERENCE.md), m."""


@dataclass
class Footprint:
    """The outline (N, 2) m of one camera's image on the plane, and the camera centre (3,) m."""

    camera: str
    outline: np.ndarray
    centre: np.ndarray
    complete: bool


def border_pixels(width: int, height: int, per_edge: int = 32) -> np.ndarray:
    """Pixels (4 * per_edge, 2) around the image border, clockwise from the top-left corner."""
    u = np.linspace(0.0, width - 1.0, per_edge, endpoint=False)
    v = np.linspace(0.0, height - 1.0, per_edge, endpoint=False)
    top = np.stack([u, np.zeros_like(u)], 1)
    right = np.stack([np.full_like(v, width - 1.0), v], 1)
    bottom = np.stack([(width - 1.0) - u, np.full_like(u, height - 1.0)], 1)
    left = np.stack([np.zeros_like(v), (height - 1.0) - v], 1)
    out: np.ndarray = np.concatenate([top, right, bottom, left])
    return out


def on_plane(cam: ResultCamera, uv: np.ndarray, height_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) of ``cam`` -> points (N, 2) x, y on the plane z = height_m, valid mask (N,)."""
    model = cameras.get(cam.model)
    rays, ok = model.unproject(np.asarray(cam.values, dtype=float), uv)
    T = np.asarray(cam.T_ref_cam, dtype=float)
    d = rays @ T[:3, :3].T
    c = T[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (height_m - c[2]) / d[:, 2]
    ok = ok & np.isfinite(s) & (s > 0)
    pts = c[None, :2] + np.where(ok, s, 0.0)[:, None] * d[:, :2]
    return pts, ok


def footprints(result: Result, height_m: float, sizes: dict[str, tuple[int, int]]
               ) -> list[Footprint]:
    """Each camera's footprint on the plane; ``sizes`` camera -> (width, height) px."""
    out = []
    for cam in result.cameras:
        w, h = sizes[cam.name]
        try:
            pts, ok = on_plane(cam, border_pixels(w, h), height_m)
        except (KeyError, ValueError, ImportError) as exc:
            log.warning("camera %s: no footprint (%s)", cam.name, exc)
            continue
        out.append(Footprint(cam.name, pts[ok], np.asarray(cam.T_ref_cam)[:3, 3], bool(ok.all())))
    return out


def coverage_raster(prints: list[Footprint], step_m: float = 0.01
                    ) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """Count (ny, nx) of footprints covering each cell of a grid over all footprints, and the
    extent (xmin, xmax, ymin, ymax) m."""
    from matplotlib.path import Path

    shapes = [f.outline for f in prints if len(f.outline) >= 3]
    if not shapes:
        return np.zeros((1, 1), dtype=int), (0.0, 1.0, 0.0, 1.0)
    allp = np.concatenate(shapes)
    xmin, ymin = allp.min(0) - step_m
    xmax, ymax = allp.max(0) + step_m
    n_x = int(min(800, max(2, np.ceil((xmax - xmin) / step_m))))
    n_y = int(min(800, max(2, np.ceil((ymax - ymin) / step_m))))
    xs = np.linspace(xmin, xmax, n_x)
    ys = np.linspace(ymin, ymax, n_y)
    gx, gy = np.meshgrid(xs, ys)
    cells = np.stack([gx.ravel(), gy.ravel()], 1)
    count = np.zeros(len(cells), dtype=int)
    for s in shapes:
        count += Path(s).contains_points(cells)
    return count.reshape(n_y, n_x), (float(xmin), float(xmax), float(ymin), float(ymax))
