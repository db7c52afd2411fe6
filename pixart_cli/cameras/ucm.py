"""Unified camera model (Geyer/Mei), visgeom's ``ucm`` ``[xi, fu, fv, u0, v0]``.

``rho = |X|``, ``d = z + xi rho``, ``u = fu x/d + u0``, ``v = fv y/d + v0``.

Domain: ``z > -min(xi, 1/xi) rho`` (for xi <= 1 this is d > 0; for xi > 1 the point must be on the
far side of the unit sphere as seen from the projection centre (0, 0, -xi), the near side folds over
it). With xi > 1 the image is the disc ``r^2 <= 1/(xi^2 - 1)`` in normalised coordinates.
"""

from __future__ import annotations

import logging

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


def ucm_normalised(xi: float, P: Array, jac: bool
                   ) -> tuple[Array, Array, Mask, Array | None, Array | None]:
    """UCM normalised coordinates of points (N, 3): mx, my (N,), validity, and if ``jac``
    d(mx, my)/dX (N, 2, 3) and d(mx, my)/dxi (N, 2). Shared with mei."""
    x, y, z = P.T
    rho = np.sqrt(x * x + y * y + z * z)
    d = z + xi * rho
    w = min(xi, 1.0 / xi) if xi > 0 else 0.0
    valid = (rho > 0) & (z > -w * rho) & (d > 0)
    id_ = 1.0 / np.where(valid, d, 1.0)
    mx, my = x * id_, y * id_
    if not jac:
        return mx, my, valid, None, None
    irho = 1.0 / np.where(rho > 0, rho, 1.0)
    gd = np.stack([xi * x * irho, xi * y * irho, 1.0 + xi * z * irho], axis=1)
    J = np.empty((len(P), 2, 3))
    J[:, 0, :] = -(mx * id_)[:, None] * gd
    J[:, 1, :] = -(my * id_)[:, None] * gd
    J[:, 0, 0] += id_
    J[:, 1, 1] += id_
    Jxi = np.stack([-mx * id_ * rho, -my * id_ * rho], axis=1)
    return mx, my, valid, J, Jxi


def ucm_lift(xi: float, mx: Array, my: Array) -> tuple[Array, Mask]:
    """Unit rays (N, 3) of normalised UCM coordinates, and validity (the far intersection of the
    line from (0, 0, -xi) with the unit sphere). Shared with mei."""
    r2 = mx * mx + my * my
    disc = 1.0 + (1.0 - xi * xi) * r2
    valid = np.isfinite(r2) & (disc >= 0)
    t = (xi + np.sqrt(np.where(valid, disc, 0.0))) / (1.0 + np.where(valid, r2, 0.0))
    m = np.stack([t * mx, t * my, t - xi], axis=1)
    rays = normalize_rays(np.where(valid[:, None], m, 0.0))
    return rays, valid


class UCM(CameraModel):
    """UCM with visgeom's bounds (xi in [0, 3])."""

    name = "ucm"
    params = ("xi", "fu", "fv", "u0", "v0")

    def bounds(self) -> tuple[Array, Array]:
        return bounds_of((0.0, 3.0), FOCAL_BOUNDS, FOCAL_BOUNDS, CENTRE_BOUNDS, CENTRE_BOUNDS)

    def _eval(self, values: ArrayLike, X: ArrayLike, jac: bool
              ) -> tuple[Array, Mask, Array | None, Array | None]:
        xi, fu, fv, u0, v0 = self.values_of(values)
        P = as_points(X)
        mx, my, valid, Jm, Jxi = ucm_normalised(xi, P, jac)
        uv = np.stack([fu * mx + u0, fv * my + v0], axis=1)
        if not jac:
            return uv, valid, None, None
        assert Jm is not None and Jxi is not None
        F = np.array([fu, fv])
        JX = F[None, :, None] * Jm
        Jp = np.zeros((len(P), 2, 5))
        Jp[:, :, 0] = F[None, :] * Jxi
        Jp[:, 0, 1] = mx
        Jp[:, 1, 2] = my
        Jp[:, 0, 3] = 1.0
        Jp[:, 1, 4] = 1.0
        return uv, valid, JX, Jp

    def unproject(self, values: ArrayLike, uv: ArrayLike) -> tuple[Array, Mask]:
        xi, fu, fv, u0, v0 = self.values_of(values)
        q = as_pixels(uv)
        return ucm_lift(xi, (q[:, 0] - u0) / fu, (q[:, 1] - v0) / fv)

    def from_pinhole(self, fx: float, fy: float, cx: float, cy: float) -> Array:
        """xi = 0: exactly the pinhole."""
        return np.array([0.0, fx, fy, cx, cy], dtype=float)


MODEL = UCM()
