"""Kannala-Brandt fisheye model, ``kb`` ``[fx, fy, cx, cy, k1, k2, k3, k4]``, as ``cv2.fisheye``.

``r = sqrt(x^2 + y^2)``, ``theta = atan2(r, z)`` (the angle from the optical axis, so points behind
the camera have theta > pi/2), ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 +
k4 theta^8)``, ``u = fx theta_d x/r + cx``, ``v = fy theta_d y/r + cy``.
For z > 0 this is exactly ``cv2.fisheye.projectPoints`` (which uses theta = atan(r/z)).

Domain: 0 < theta < theta_max, where theta_max is pi or the first angle at which theta_d stops
increasing (d theta_d / d theta = 0), whichever is smaller. Unprojection solves theta_d(theta) for
theta by Newton iterations; non-converged points are flagged invalid.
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
)
from pixart_cli.cameras.distortion import smallest_positive_root

log = logging.getLogger(__name__)

K_BOUNDS = (-10.0, 10.0)
#: theta / z below which 1/theta - ... series replace cancelling expressions (truncation ~t^6).
_SERIES_T = 1e-3
MAX_ITER = 40
TOL = 1e-14


class KannalaBrandt(CameraModel):
    """Kannala-Brandt with four coefficients (OpenCV fisheye)."""

    name = "kb"
    params = ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4")

    def bounds(self) -> tuple[Array, Array]:
        return bounds_of(FOCAL_BOUNDS, FOCAL_BOUNDS, CENTRE_BOUNDS, CENTRE_BOUNDS,
                         K_BOUNDS, K_BOUNDS, K_BOUNDS, K_BOUNDS)

    @staticmethod
    def theta_max(k: Array) -> float:
        """Largest field angle (rad, <= pi) up to which theta_d is increasing."""
        s = smallest_positive_root([1.0, 3 * k[0], 5 * k[1], 7 * k[2], 9 * k[3]])
        return min(math.pi, math.sqrt(s)) if math.isfinite(s) else math.pi

    def _eval(self, values: ArrayLike, X: ArrayLike, jac: bool
              ) -> tuple[Array, Mask, Array | None, Array | None]:
        v = self.values_of(values)
        fx, fy, cx, cy = v[:4]
        k = v[4:]
        P = as_points(X)
        x, y, z = P.T
        r2 = x * x + y * y
        r = np.sqrt(r2)
        rho2 = r2 + z * z
        theta = np.arctan2(r, z)
        computable = (rho2 > 0) & ((r > 1e-12 * np.sqrt(rho2)) | (z > 0))
        valid = computable & (theta < self.theta_max(k))
        t2 = theta * theta
        poly = 1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3])))
        # q = theta / r, with its limit 1/z on the axis in front of the camera
        series = (z > 0) & (r < _SERIES_T * z)
        zs = np.where(z > 0, z, 1.0)
        rs = np.where(r > 0, r, 1.0)
        ts = r / zs
        q = np.where(series, (1.0 - ts * ts / 3.0 + ts ** 4 / 5.0) / zs, theta / rs)
        q = np.where(computable, q, 0.0)  # uv beyond the fold is still computed (as cv2 does)
        f = q * poly
        uv = np.stack([fx * f * x + cx, fy * f * y + cy], axis=1)
        if not jac:
            return uv, valid, None, None
        n = len(P)
        dpoly = k[0] + t2 * (2 * k[1] + t2 * (3 * k[2] + t2 * 4 * k[3]))  # d poly / d(theta^2)
        irho2 = 1.0 / np.where(rho2 > 0, rho2, 1.0)
        # (dq/dr)/r, series -2/3 + 4 t^2/5 - 6 t^4/7 over z^3 near the axis
        qr_r = np.where(series, (-2.0 / 3.0 + 0.8 * ts * ts - 6.0 / 7.0 * ts ** 4) / zs ** 3,
                        (z * r * irho2 - theta) / (rs * rs * rs))
        fr_r = qr_r * poly + 2.0 * q * q * dpoly * z * irho2   # (df/dr)/r
        fz = -(poly + 2.0 * t2 * dpoly) * irho2
        fr_r = np.where(valid, fr_r, 0.0)
        fz = np.where(valid, fz, 0.0)
        JX = np.empty((n, 2, 3))
        JX[:, 0, 0] = fx * (f + x * x * fr_r)
        JX[:, 0, 1] = fx * x * y * fr_r
        JX[:, 0, 2] = fx * x * fz
        JX[:, 1, 0] = fy * x * y * fr_r
        JX[:, 1, 1] = fy * (f + y * y * fr_r)
        JX[:, 1, 2] = fy * y * fz
        Jp = np.zeros((n, 2, 8))
        Jp[:, 0, 0] = f * x
        Jp[:, 1, 1] = f * y
        Jp[:, 0, 2] = 1.0
        Jp[:, 1, 3] = 1.0
        tp = t2.copy()
        for i in range(4):
            Jp[:, 0, 4 + i] = fx * x * q * tp
            Jp[:, 1, 4 + i] = fy * y * q * tp
            tp = tp * t2
        return uv, valid, JX, Jp

    def unproject(self, values: ArrayLike, uv: ArrayLike) -> tuple[Array, Mask]:
        v = self.values_of(values)
        k = v[4:]
        q = as_pixels(uv)
        mx = (q[:, 0] - v[2]) / v[0]
        my = (q[:, 1] - v[3]) / v[1]
        td = np.hypot(mx, my)
        finite = np.isfinite(td)
        td = np.where(finite, td, 0.0)
        tmax = self.theta_max(k)

        def g(t: Array) -> tuple[Array, Array]:
            t2 = t * t
            val = t * (1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))))
            der = 1.0 + t2 * (3 * k[0] + t2 * (5 * k[1] + t2 * (7 * k[2] + t2 * 9 * k[3])))
            return val, der

        theta = np.minimum(td, 0.999 * tmax)
        for _ in range(MAX_ITER):
            val, der = g(theta)
            step = (val - td) / np.where(der > 1e-12, der, 1e-12)
            theta = np.clip(theta - step, 0.0, tmax)
            if np.all(np.abs(step) <= TOL * (1.0 + theta)):
                break
        val, _ = g(theta)
        valid = finite & (np.abs(val - td) <= 1e-12 * (1.0 + td)) & (theta < tmax)
        s = np.sin(theta) / np.where(td > 0, td, 1.0)
        rays = np.stack([s * mx, s * my, np.cos(theta)], axis=1)
        rays[td == 0] = [0.0, 0.0, 1.0]
        rays[~valid] = 0.0
        return rays, valid

    def from_pinhole(self, fx: float, fy: float, cx: float, cy: float) -> Array:
        """The Taylor series of tan(theta) (theta + theta^3/3 + 2 theta^5/15 + ...): agrees with the
        pinhole to O(theta^11) near the centre."""
        return np.array([fx, fy, cx, cy, 1 / 3, 2 / 15, 17 / 315, 62 / 2835], dtype=float)


MODEL = KannalaBrandt()
