"""Double sphere camera model (Usenko, Demmel, Cremers 2018), ``ds`` ``[fx, fy, cx, cy, xi, alpha]``.

``d1 = |X|``, ``a = xi d1 + z``, ``d2 = sqrt(x^2 + y^2 + a^2)``, ``D = alpha d2 + (1 - alpha) a``,
``u = fx x/D + cx``, ``v = fy y/D + cy``.

Domain (paper, eq. 43): ``z > -w2 d1`` with ``w1 = alpha/(1-alpha)`` for alpha <= 0.5 else
``(1-alpha)/alpha``, ``w2 = (w1 + xi)/sqrt(2 w1 xi + xi^2 + 1)``. With alpha > 0.5 the image is the
disc ``r^2 <= 1/(2 alpha - 1)`` in normalised coordinates. Bounds xi in [-1, 1], alpha in [0, 1].
"""

from __future__ import annotations

import logging
import math

import numpy as np
from numpy.typing import ArrayLike

from pixart_cli.cameras.base import (
    CENTRE_BOUNDS,
    FOCAL_BOUNDS,
    Array,
    CameraModel,
    Mask,
    as_pixels,
    as_points,
    bounds_of,
    normalize_rays,
)

log = logging.getLogger(__name__)


class DoubleSphere(CameraModel):
    """Double sphere model."""

    name = "ds"
    params = ("fx", "fy", "cx", "cy", "xi", "alpha")

    def bounds(self) -> tuple[Array, Array]:
        return bounds_of(FOCAL_BOUNDS, FOCAL_BOUNDS, CENTRE_BOUNDS, CENTRE_BOUNDS,
                         (-1.0, 1.0), (0.0, 1.0))

    @staticmethod
    def _w2(xi: float, alpha: float) -> float:
        if alpha >= 1.0:
            w1 = 0.0
        else:
            w1 = alpha / (1.0 - alpha) if alpha <= 0.5 else (1.0 - alpha) / alpha
        den = math.sqrt(max(2.0 * w1 * xi + xi * xi + 1.0, 1e-300))
        return (w1 + xi) / den

    def _eval(self, values: ArrayLike, X: ArrayLike, jac: bool
              ) -> tuple[Array, Mask, Array | None, Array | None]:
        fx, fy, cx, cy, xi, alpha = self.values_of(values)
        P = as_points(X)
        x, y, z = P.T
        r2 = x * x + y * y
        d1 = np.sqrt(r2 + z * z)
        a = xi * d1 + z
        d2 = np.sqrt(r2 + a * a)
        D = alpha * d2 + (1.0 - alpha) * a
        valid = (d1 > 0) & (z > -self._w2(xi, alpha) * d1) & (D > 0)
        iD = 1.0 / np.where(valid, D, 1.0)
        mx, my = x * iD, y * iD
        uv = np.stack([fx * mx + cx, fy * my + cy], axis=1)
        if not jac:
            return uv, valid, None, None
        n = len(P)
        id1 = 1.0 / np.where(d1 > 0, d1, 1.0)
        id2 = 1.0 / np.where(d2 > 0, d2, 1.0)
        ga = xi * P * id1[:, None]
        ga[:, 2] += 1.0
        gd2 = (np.stack([x, y, np.zeros(n)], axis=1) + a[:, None] * ga) * id2[:, None]
        gD = alpha * gd2 + (1.0 - alpha) * ga
        JX = np.empty((n, 2, 3))
        JX[:, 0, :] = -(fx * mx * iD)[:, None] * gD
        JX[:, 1, :] = -(fy * my * iD)[:, None] * gD
        JX[:, 0, 0] += fx * iD
        JX[:, 1, 1] += fy * iD
        dD_xi = alpha * a * d1 * id2 + (1.0 - alpha) * d1
        dD_alpha = d2 - a
        Jp = np.zeros((n, 2, 6))
        Jp[:, 0, 0] = mx
        Jp[:, 1, 1] = my
        Jp[:, 0, 2] = 1.0
        Jp[:, 1, 3] = 1.0
        Jp[:, 0, 4] = -fx * mx * iD * dD_xi
        Jp[:, 1, 4] = -fy * my * iD * dD_xi
        Jp[:, 0, 5] = -fx * mx * iD * dD_alpha
        Jp[:, 1, 5] = -fy * my * iD * dD_alpha
        return uv, valid, JX, Jp

    def unproject(self, values: ArrayLike, uv: ArrayLike) -> tuple[Array, Mask]:
        fx, fy, cx, cy, xi, alpha = self.values_of(values)
        q = as_pixels(uv)
        mx = (q[:, 0] - cx) / fx
        my = (q[:, 1] - cy) / fy
        r2 = mx * mx + my * my
        disc = 1.0 - (2.0 * alpha - 1.0) * r2
        valid = np.isfinite(r2) & (disc > 0 if alpha > 0.5 else disc >= 0)
        den = alpha * np.sqrt(np.where(valid, disc, 1.0)) + 1.0 - alpha
        valid &= den > 0
        mz = (1.0 - alpha * alpha * r2) / np.where(valid, den, 1.0)
        disc2 = mz * mz + (1.0 - xi * xi) * r2
        valid &= disc2 >= 0
        k = (mz * xi + np.sqrt(np.where(valid, disc2, 0.0))) / np.where(valid, mz * mz + r2, 1.0)
        m = np.stack([k * mx, k * my, k * mz - xi], axis=1)
        rays = normalize_rays(np.where(valid[:, None], m, 0.0))
        # the ray must also lie in the projection's domain (the second sphere folds for xi < 0)
        valid &= rays[:, 2] > -self._w2(xi, alpha)
        rays[~valid] = 0.0
        return rays, valid

    def from_pinhole(self, fx: float, fy: float, cx: float, cy: float) -> Array:
        """xi = 0, alpha = 0: exactly the pinhole."""
        return np.array([fx, fy, cx, cy, 0.0, 0.0], dtype=float)


MODEL = DoubleSphere()
