"""Ideal pinhole camera ``[fx, fy, cx, cy]``: ``u = fx x/z + cx``, ``v = fy y/z + cy``.

Domain: z > 0. Unprojection is closed form and valid for every pixel.
"""

from __future__ import annotations

import logging

import numpy as np
from numpy.typing import ArrayLike

from pixart_cli.cameras.base import (
    CENTRE_BOUNDS,
    FOCAL_BOUNDS,
    Array,
    BroadcastModel,
    Mask,
    as_pixels,
    bounds_of,
    normalize_rays,
)

log = logging.getLogger(__name__)


class Pinhole(BroadcastModel):
    """Undistorted pinhole. Points with z <= 0 are invalid (uv then computed with z = 1)."""

    name = "pinhole"
    params = ("fx", "fy", "cx", "cy")

    def bounds(self) -> tuple[Array, Array]:
        return bounds_of(FOCAL_BOUNDS, FOCAL_BOUNDS, CENTRE_BOUNDS, CENTRE_BOUNDS)

    @staticmethod
    def _formulas(v: Array, P: Array, jac: bool
                  ) -> tuple[Array, Mask, Array | None, Array | None]:
        """The projection with parameters ``v`` (4,) or per point (4, N)."""
        fx, fy, cx, cy = v
        x, y, z = P.T
        valid = z > 0
        zs = np.where(valid, z, 1.0)
        iz = 1.0 / zs
        mx, my = x * iz, y * iz
        uv = np.stack([fx * mx + cx, fy * my + cy], axis=1)
        if not jac:
            return uv, valid, None, None
        n = len(P)
        # built as (2, c, N) rows (contiguous writes), returned as (N, 2, c) views
        JX = np.zeros((2, 3, n))
        JX[0, 0] = fx * iz
        JX[0, 2] = -fx * mx * iz
        JX[1, 1] = fy * iz
        JX[1, 2] = -fy * my * iz
        Jp = np.zeros((2, 4, n))
        Jp[0, 0] = mx
        Jp[0, 2] = 1.0
        Jp[1, 1] = my
        Jp[1, 3] = 1.0
        return uv, valid, JX.transpose(2, 0, 1), Jp.transpose(2, 0, 1)

    def unproject(self, values: ArrayLike, uv: ArrayLike) -> tuple[Array, Mask]:
        fx, fy, cx, cy = self.values_of(values)
        q = as_pixels(uv)
        m = np.stack([(q[:, 0] - cx) / fx, (q[:, 1] - cy) / fy, np.ones(len(q))], axis=1)
        valid = np.all(np.isfinite(m), axis=1)
        return normalize_rays(np.where(valid[:, None], m, 0.0)), valid

    def from_pinhole(self, fx: float, fy: float, cx: float, cy: float) -> Array:
        return np.array([fx, fy, cx, cy], dtype=float)


MODEL = Pinhole()
