"""Enhanced unified camera model (Khomutenko et al. 2016), visgeom's ``eucm``
``[alpha, beta, fu, fv, u0, v0]``.

``rho = sqrt(beta (x^2 + y^2) + z^2)``, ``d = alpha rho + (1 - alpha) z``,
``u = fu x/d + u0``, ``v = fv y/d + v0``.

Domain (REFERENCE.md section 4): ``d > 0`` and, for alpha > 0.5, ``z/d >= (alpha-1)/(2 alpha-1)``
(equivalently ``z >= -(1-alpha)/alpha * rho``). With alpha > 0.5 the image is the disc
``r^2 < 1/(beta (2 alpha - 1))`` in normalised coordinates ``m = ((u-u0)/fu, (v-v0)/fv)``; pixels
outside it have no ray. To first order in the field angle only alpha*beta matters.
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


class EUCM(BroadcastModel):
    """EUCM with visgeom's parameter order and bounds (alpha in [0, 1], beta in [0.1, 10])."""

    name = "eucm"
    params = ("alpha", "beta", "fu", "fv", "u0", "v0")

    def bounds(self) -> tuple[Array, Array]:
        return bounds_of((0.0, 1.0), (0.1, 10.0), FOCAL_BOUNDS, FOCAL_BOUNDS,
                         CENTRE_BOUNDS, CENTRE_BOUNDS)

    @staticmethod
    def _formulas(v: Array, P: Array, jac: bool
                  ) -> tuple[Array, Mask, Array | None, Array | None]:
        """The projection with parameters ``v`` (6,) or per point (6, N)."""
        alpha, beta, fu, fv, u0, v0 = v
        x, y, z = P.T
        r2 = x * x + y * y
        rho = np.sqrt(beta * r2 + z * z)
        d = alpha * rho + (1.0 - alpha) * z
        valid = d > 0
        wide = alpha > 0.5
        if np.any(wide):
            # z/d >= (alpha-1)/(2 alpha-1), multiplied out by d (> 0) and 2 alpha - 1 (> 0)
            valid &= ~wide | (z * (2.0 * alpha - 1.0) >= (alpha - 1.0) * d)
        ds = np.where(valid, d, 1.0)
        id_ = 1.0 / ds
        mx, my = x * id_, y * id_
        uv = np.stack([fu * mx + u0, fv * my + v0], axis=1)
        if not jac:
            return uv, valid, None, None
        n = len(P)
        irho = 1.0 / np.where(rho > 0, rho, 1.0)
        # gradient of d with respect to X, (3, N); the Jacobians are built as (2, c, N) rows
        # (contiguous writes) and returned as (N, 2, c) views
        gd = np.stack([alpha * beta * x * irho, alpha * beta * y * irho,
                       alpha * z * irho + (1.0 - alpha)])
        JX = np.empty((2, 3, n))
        JX[0] = -(fu * mx * id_) * gd
        JX[1] = -(fv * my * id_) * gd
        JX[0, 0] += fu * id_
        JX[1, 1] += fv * id_
        dd_alpha = rho - z
        dd_beta = alpha * r2 * 0.5 * irho
        Jp = np.zeros((2, 6, n))
        Jp[0, 0] = -fu * mx * id_ * dd_alpha
        Jp[1, 0] = -fv * my * id_ * dd_alpha
        Jp[0, 1] = -fu * mx * id_ * dd_beta
        Jp[1, 1] = -fv * my * id_ * dd_beta
        Jp[0, 2] = mx
        Jp[1, 3] = my
        Jp[0, 4] = 1.0
        Jp[1, 5] = 1.0
        return uv, valid, JX.transpose(2, 0, 1), Jp.transpose(2, 0, 1)

    def unproject(self, values: ArrayLike, uv: ArrayLike) -> tuple[Array, Mask]:
        alpha, beta, fu, fv, u0, v0 = self.values_of(values)
        q = as_pixels(uv)
        mx = (q[:, 0] - u0) / fu
        my = (q[:, 1] - v0) / fv
        r2 = mx * mx + my * my
        disc = 1.0 - (2.0 * alpha - 1.0) * beta * r2
        valid = np.isfinite(r2) & (disc > 0 if alpha > 0.5 else disc >= 0)
        den = alpha * np.sqrt(np.where(valid, disc, 1.0)) + (1.0 - alpha)
        valid &= den > 0
        mz = (1.0 - beta * alpha * alpha * r2) / np.where(valid, den, 1.0)
        m = np.stack([mx, my, mz], axis=1)
        rays = normalize_rays(np.where(valid[:, None], m, 0.0))
        return rays, valid

    def from_pinhole(self, fx: float, fy: float, cx: float, cy: float) -> Array:
        """alpha = 0 (then EUCM is exactly the pinhole; beta = 1 has no effect there)."""
        return np.array([0.0, 1.0, fx, fy, cx, cy], dtype=float)


MODEL = EUCM()
