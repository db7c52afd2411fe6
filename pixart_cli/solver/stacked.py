"""Matrix-vector products and cross products over stacks of 3-vectors, the inner dimension
unrolled.

For (N, 3, 3) x (N, 3) these are 2-3x faster than ``np.matmul`` with a trailing axis or
``np.cross`` (measured with numpy 2 on the solver's shapes); matrix-matrix stacks stay with
``np.matmul``/``np.einsum``, which are faster there.
"""

from __future__ import annotations

import numpy as np


def bmv(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``A @ x`` for stacks ``A`` (..., a, k) and ``x`` (..., k)."""
    k = A.shape[-1]
    out = A[..., :, 0] * x[..., 0, None]
    for i in range(1, k):
        out += A[..., :, i] * x[..., i, None]
    return out


def btmv(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``A^T @ x`` for stacks ``A`` (..., k, a) and ``x`` (..., k)."""
    k = A.shape[-2]
    out = A[..., 0, :] * x[..., 0, None]
    for i in range(1, k):
        out += A[..., i, :] * x[..., i, None]
    return out


def cross_rows(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Each row of ``A`` (N, r, 3) crossed with ``v`` (N, 3): ``A[n, i] x v[n]``."""
    a0, a1, a2 = A[..., 0], A[..., 1], A[..., 2]
    v0, v1, v2 = v[:, None, 0], v[:, None, 1], v[:, None, 2]
    return np.stack([a1 * v2 - a2 * v1, a2 * v0 - a0 * v2, a0 * v1 - a1 * v0], axis=-1)
