"""Pose helpers of the simulator on top of :mod:`pixart_cli.geometry` (frames in docs/conventions.md).

``T_a_b`` is a 4x4 homogeneous transform mapping frame-b points into frame a (``X_a = R X_b + t``).
Rotation vectors are axis * angle in radians.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from pixart_cli import geometry

log = logging.getLogger(__name__)

Array = NDArray[np.float64]


def make_T(R: Array, t: Sequence[float] | Array) -> Array:
    """(3, 3) rotation and (3,) translation -> (4, 4) transform."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=float)
    return T


def small_rotation(rng: np.random.Generator, max_rad: float) -> Array:
    """A random rotation matrix whose rotation vector has each component uniform in +-max_rad."""
    return geometry.rotvec_to_matrix(rng.uniform(-max_rad, max_rad, size=3))
