"""Robust losses on the whitened residual norm of each point, applied by IRLS weights.

For a point with whitened residual norm ``s`` (2 coordinates) and scale ``k`` (sigmas), the point's
cost is ``0.5 * rho(s^2)`` with

- linear: ``rho(z) = z``
- huber:  ``rho(z) = z`` for ``z <= k^2``, else ``2 k sqrt(z) - k^2``
- cauchy: ``rho(z) = k^2 log(1 + z / k^2)``

and the IRLS weight is ``rho'(z)`` (1 for linear). Each Gauss-Newton step solves the normal
equations weighted by ``rho'`` (no second-order Triggs correction).
"""

from __future__ import annotations

import logging

import numpy as np

from pixart_cli.solver.losses import LOSSES  # noqa: F401  (the one list, re-exported)

log = logging.getLogger(__name__)


def rho(loss: str, z: np.ndarray, k: float) -> np.ndarray:
    """Loss of squared whitened norms ``z`` (M,); see the module docstring."""
    if loss == "linear":
        return z
    if loss == "huber":
        s = np.sqrt(z)
        return np.where(s <= k, z, 2.0 * k * s - k * k)
    if loss == "cauchy":
        return k * k * np.log1p(z / (k * k))
    raise ValueError(f"unknown loss {loss!r}, choose one of {', '.join(LOSSES)}")


def weight(loss: str, z: np.ndarray, k: float) -> np.ndarray:
    """IRLS weight ``rho'(z)`` (M,) in [0, 1]."""
    if loss == "linear":
        return np.ones_like(z)
    if loss == "huber":
        s = np.sqrt(z)
        return np.where(s <= k, 1.0, k / np.maximum(s, 1e-300))
    if loss == "cauchy":
        return 1.0 / (1.0 + z / (k * k))
    raise ValueError(f"unknown loss {loss!r}, choose one of {', '.join(LOSSES)}")
