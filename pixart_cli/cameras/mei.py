"""Mei's unified model with distortion, visgeom's ``mei``
``[xi, k1, k2, k3, k4, k5, fu, fv, u0, v0]``.

UCM's normalised point ``(xn, yn) = (x, y)/(z + xi |X|)`` (:mod:`pixart_cli.cameras.ucm`), distorted
with radial ``1 + k1 r^2 + k2 r^4 + k3 r^6`` and tangential ``2 k4 xn yn + k5 (r^2 + 2 xn^2)``,
``2 k5 xn yn + k4 (r^2 + 2 yn^2)`` (k4, k5 play OpenCV's p1, p2), then ``u = fu xd + u0``.

Domain: UCM's domain, and the normalised point inside the invertible region of the distortion
(:mod:`pixart_cli.cameras.distortion`). Unprojection: Newton undistortion then UCM lifting.
"""

from __future__ import annotations

import logging

import numpy as np
from numpy.typing import ArrayLike

from pixart_cli.cameras import distortion
from pixart_cli.cameras.base import (
    CENTRE_BOUNDS,
    FOCAL_BOUNDS,
    Array,
    CameraModel,
    Mask,
    as_pixels,
    as_points,
    bounds_of,
)
from pixart_cli.cameras.ucm import ucm_lift, ucm_normalised

log = logging.getLogger(__name__)

K_BOUNDS = (-10.0, 10.0)


class Mei(CameraModel):
    """Mei's model with visgeom's bounds (xi in [0, 3], k1..k5 in [-10, 10])."""

    name = "mei"
    params = ("xi", "k1", "k2", "k3", "k4", "k5", "fu", "fv", "u0", "v0")

    def bounds(self) -> tuple[Array, Array]:
        return bounds_of((0.0, 3.0), *([K_BOUNDS] * 5), FOCAL_BOUNDS, FOCAL_BOUNDS,
                         CENTRE_BOUNDS, CENTRE_BOUNDS)

    def _eval(self, values: ArrayLike, X: ArrayLike, jac: bool
              ) -> tuple[Array, Mask, Array | None, Array | None]:
        v = self.values_of(values)
        xi = float(v[0])
        k = v[1:6]  # k1, k2, k3 radial; k4, k5 tangential = the helper's (k1, k2, k3, p1, p2)
        fu, fv, u0, v0 = v[6:]
        P = as_points(X)
        mx, my, valid, Jm, Jxi = ucm_normalised(xi, P, jac)
        xd, yd, Jn, Jk = distortion.distort(mx, my, k, jac=True, jac_params=jac)
        assert Jn is not None
        valid = valid & distortion.in_domain(mx, my, Jn, k)
        uv = np.stack([fu * xd + u0, fv * yd + v0], axis=1)
        if not jac:
            return uv, valid, None, None
        assert Jk is not None
        assert Jm is not None and Jxi is not None
        F = np.array([fu, fv])
        JX = F[None, :, None] * (Jn[:, :, 0, None] * Jm[:, None, 0, :]
                                 + Jn[:, :, 1, None] * Jm[:, None, 1, :])
        Jp = np.zeros((len(P), 2, 10))
        Jp[:, :, 0] = F[None, :] * (Jn[:, :, 0] * Jxi[:, None, 0] + Jn[:, :, 1] * Jxi[:, None, 1])
        Jp[:, :, 1:6] = F[None, :, None] * Jk
        Jp[:, 0, 6] = xd
        Jp[:, 1, 7] = yd
        Jp[:, 0, 8] = 1.0
        Jp[:, 1, 9] = 1.0
        return uv, valid, JX, Jp

    def unproject(self, values: ArrayLike, uv: ArrayLike) -> tuple[Array, Mask]:
        v = self.values_of(values)
        q = as_pixels(uv)
        xd = (q[:, 0] - v[8]) / v[6]
        yd = (q[:, 1] - v[9]) / v[7]
        mx, my, ok = distortion.undistort(xd, yd, v[1:6])
        rays, ok2 = ucm_lift(float(v[0]), mx, my)
        valid = ok & ok2
        rays[~valid] = 0.0
        return rays, valid

    def from_pinhole(self, fx: float, fy: float, cx: float, cy: float) -> Array:
        """xi = 0 and no distortion: exactly the pinhole."""
        return np.array([0.0, 0, 0, 0, 0, 0, fx, fy, cx, cy], dtype=float)


MODEL = Mei()
