"""Pinhole with OpenCV's radial-tangential distortion, ``radtan``
``[fx, fy, cx, cy, k1, k2, p1, p2, k3]`` (exactly ``cv2.projectPoints`` with distCoeffs
``(k1, k2, p1, p2, k3)`` for z > 0).

``(x', y') = (x/z, y/z)``, distorted by :mod:`pixart_cli.cameras.distortion`, then
``u = fx x'' + cx``, ``v = fy y'' + cy``.

Domain: z > 0 and the normalised point inside the invertible region of the distortion (below the
fold of the radial polynomial, positive Jacobian determinant). Unprojection: Newton iterations;
non-converged points are flagged invalid.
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
    normalize_rays,
    per_point,
)

log = logging.getLogger(__name__)

K_BOUNDS = (-10.0, 10.0)
P_BOUNDS = (-1.0, 1.0)


class RadTan(CameraModel):
    """OpenCV's 5-coefficient distortion model."""

    name = "radtan"
    params = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")

    def bounds(self) -> tuple[Array, Array]:
        return bounds_of(FOCAL_BOUNDS, FOCAL_BOUNDS, CENTRE_BOUNDS, CENTRE_BOUNDS,
                         K_BOUNDS, K_BOUNDS, P_BOUNDS, P_BOUNDS, K_BOUNDS)

    @staticmethod
    def _k(v: Array) -> Array:
        """(k1, k2, k3, p1, p2) in the distortion helper's order (of (9,) or per point (9, N))."""
        return v[[4, 5, 8, 6, 7]]

    def _eval(self, values: ArrayLike, X: ArrayLike, jac: bool
              ) -> tuple[Array, Mask, Array | None, Array | None]:
        v = self.values_of(values)
        k = self._k(v)
        s_max = distortion.radial_limit(float(k[0]), float(k[1]), float(k[2]))
        return self._formulas(v, k, s_max, as_points(X), jac)

    def _eval_rows(self, values: list[Array], lengths: list[int], X: Array
                   ) -> tuple[Array, Mask, Array, Array]:
        V = per_point(values, lengths)                                        # (9, N)
        s_max = np.repeat([distortion.radial_limit(float(v[4]), float(v[5]), float(v[8]))
                           for v in values], lengths)
        uv, valid, JX, Jp = self._formulas(V, self._k(V), s_max, as_points(X), True)
        assert JX is not None and Jp is not None
        return uv, valid, JX, Jp

    @staticmethod
    def _formulas(v: Array, k: Array, s_max: float | Array, P: Array, jac: bool
                  ) -> tuple[Array, Mask, Array | None, Array | None]:
        """The projection with parameters ``v`` (9,) or per point (9, N), ``k`` their
        distortion in the helper's order and ``s_max`` the fold (r^2) of the radial part."""
        fx, fy, cx, cy = v[:4]
        x, y, z = P.T
        front = z > 0
        iz = 1.0 / np.where(front, z, 1.0)
        xn, yn = x * iz, y * iz
        xd, yd, Jn, Jk = distortion.distort(xn, yn, k, jac=True, jac_params=jac)
        assert Jn is not None
        valid = front & distortion.in_domain(xn, yn, Jn, k, s_max)
        uv = np.stack([fx * xd + cx, fy * yd + cy], axis=1)
        if not jac:
            return uv, valid, None, None
        assert Jk is not None
        n = len(P)
        # chain rule through d(xn, yn)/dX = [[1/z, 0, -xn/z], [0, 1/z, -yn/z]], written out on
        # (2, c, N) rows (contiguous writes; returned as (N, 2, c) views)
        Jnr = Jn.transpose(1, 2, 0)                                  # (2, 2, N)
        F = np.array([fx, fy])
        F = F[:, None, None] if F.ndim == 1 else F[:, None, :]       # (2, 1, 1) or (2, 1, N)
        JX = np.empty((2, 3, n))
        JX[:, 0] = Jnr[:, 0] * iz
        JX[:, 1] = Jnr[:, 1] * iz
        JX[:, 2] = -(Jnr[:, 0] * xn + Jnr[:, 1] * yn) * iz
        JX *= F
        Jp = np.zeros((2, 9, n))
        Jp[0, 0] = xd
        Jp[1, 1] = yd
        Jp[0, 2] = 1.0
        Jp[1, 3] = 1.0
        Jkr = Jk.transpose(1, 2, 0)      # (2, 5, N) rows: k1, k2, k3, p1, p2
        np.multiply(F, Jkr[:, 0:2], out=Jp[:, 4:6])
        np.multiply(F[:, 0], Jkr[:, 2], out=Jp[:, 8])
        np.multiply(F, Jkr[:, 3:5], out=Jp[:, 6:8])
        return uv, valid, JX.transpose(2, 0, 1), Jp.transpose(2, 0, 1)

    def unproject(self, values: ArrayLike, uv: ArrayLike) -> tuple[Array, Mask]:
        v = self.values_of(values)
        q = as_pixels(uv)
        xd = (q[:, 0] - v[2]) / v[0]
        yd = (q[:, 1] - v[3]) / v[1]
        x, y, valid = distortion.undistort(xd, yd, self._k(v))
        m = np.stack([x, y, np.ones(len(q))], axis=1)
        return normalize_rays(np.where(valid[:, None], m, 0.0)), valid

    def from_pinhole(self, fx: float, fy: float, cx: float, cy: float) -> Array:
        return np.array([fx, fy, cx, cy, 0.0, 0.0, 0.0, 0.0, 0.0], dtype=float)


MODEL = RadTan()
