"""The interface every camera model implements (one module per model, registered in ``__init__``).

Shapes: ``values`` (P,) intrinsics in the registry's order; ``X`` (N, 3) points in the camera frame
(x right, y down, z forward, metres or any unit); ``uv`` (N, 2) pixels, with the centre of the top-left
pixel at (0, 0) (docs/conventions.md).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]
Mask = NDArray[np.bool_]


class CameraModel(ABC):
    """A lens model: projection with validity mask, unprojection and analytic Jacobians."""

    name: str
    params: tuple[str, ...]

    @property
    def n_params(self) -> int:
        return len(self.params)

    @abstractmethod
    def bounds(self) -> tuple[Array, Array]:
        """Lower and upper bounds (P,) of each parameter (``-inf``/``inf`` where unbounded)."""

    def check(self, values: ArrayLike) -> Array:
        """Return values as a float array; raise ValueError naming the parameter when invalid
        (wrong count, not finite, out of bounds)."""
        v = np.asarray(values, dtype=float)
        if v.shape != (self.n_params,):
            raise ValueError(f"expected {self.n_params} numbers for {self.name}, got {v.size}")
        lo, hi = self.bounds()
        for i, name in enumerate(self.params):
            if not np.isfinite(v[i]):
                raise ValueError(f"{self.name} parameter {name} is not finite")
            if not lo[i] <= v[i] <= hi[i]:
                raise ValueError(
                    f"{self.name} parameter {name} = {v[i]:g} is outside [{lo[i]:g}, {hi[i]:g}]")
        return v

    @abstractmethod
    def _eval(self, values: ArrayLike, X: ArrayLike, jac: bool
              ) -> tuple[Array, Mask, Array | None, Array | None]:
        """The model's projection: (uv, valid, d(uv)/dX, d(uv)/d(values)); the Jacobians only when
        ``jac`` (else None). Shapes as in project_jacobian."""

    def project(self, values: ArrayLike, X: ArrayLike) -> tuple[Array, Mask]:
        """Project camera-frame points (N, 3) to pixels (N, 2) and a validity mask (N,):
        False where the model cannot project the point (uv is then undefined, but finite)."""
        uv, valid, _, _ = self._eval(values, X, False)
        return uv, valid

    def project_jacobian(self, values: ArrayLike, X: ArrayLike) -> tuple[Array, Mask, Array, Array]:
        """As project, plus d(uv)/dX (N, 2, 3) and d(uv)/d(values) (N, 2, P); both are exactly
        zero at invalid points, so a solver can use them unmasked."""
        uv, valid, JX, Jp = self._eval(values, X, True)
        assert JX is not None and Jp is not None
        JX[~valid] = 0.0
        Jp[~valid] = 0.0
        return uv, valid, JX, Jp

    def project_jacobian_runs(self, values: list[Array], lengths: list[int], X: Array
                              ) -> tuple[Array, Mask, Array, Array]:
        """:meth:`project_jacobian` of consecutive runs of points, run i (``lengths[i]`` points of
        ``X`` (N, 3)) with parameters ``values[i]`` (several cameras of this model at once).
        Models whose formulas broadcast over per-point parameters evaluate all runs in one pass
        (:meth:`_eval_rows`); the others loop over the runs."""
        rows = self._eval_rows(values, lengths, X)
        if rows is not None:
            uv, valid, JX, Jp = rows
        else:
            parts = []
            o = 0
            for v, n in zip(values, lengths, strict=True):
                parts.append(self._eval(v, X[o:o + n], True))
                o += n
            uv = np.concatenate([p[0] for p in parts])
            valid = np.concatenate([p[1] for p in parts])
            JX = np.concatenate([p[2] for p in parts])    # type: ignore[misc]
            Jp = np.concatenate([p[3] for p in parts])    # type: ignore[misc]
        JX[~valid] = 0.0
        Jp[~valid] = 0.0
        return uv, valid, JX, Jp

    def _eval_rows(self, values: list[Array], lengths: list[int], X: Array
                   ) -> tuple[Array, Mask, Array, Array] | None:
        """The stacked evaluation behind :meth:`project_jacobian_runs` (None: not available)."""
        return None

    @abstractmethod
    def unproject(self, values: ArrayLike, uv: ArrayLike) -> tuple[Array, Mask]:
        """Pixels (N, 2) to unit-norm rays (N, 3) in the camera frame, and a validity mask (N,)."""

    @abstractmethod
    def from_pinhole(self, fx: float, fy: float, cx: float, cy: float) -> Array:
        """Parameter vector of this model that best matches an undistorted pinhole (a start value)."""

    def pinhole(self, values: ArrayLike) -> tuple[float, float, float, float]:
        """Approximate (fx, fy, cx, cy) of a parameter vector (for exports and PnP starts)."""
        v = np.asarray(values, dtype=float)
        names = self.params
        def pick(*cands: str) -> float:
            for c in cands:
                if c in names:
                    return float(v[names.index(c)])
            raise KeyError(cands)
        return pick("fx", "fu"), pick("fy", "fv"), pick("cx", "u0"), pick("cy", "v0")

    # ---- helpers shared by the implementations (added by the geometry/cameras owner) ----

    def values_of(self, values: ArrayLike) -> Array:
        """``values`` as a float array (P,); raises ValueError on a wrong count only (no bounds
        check, so a solver may step slightly outside; use :meth:`check` for user input)."""
        v = np.asarray(values, dtype=float).reshape(-1)
        if v.shape != (self.n_params,):
            raise ValueError(f"expected {self.n_params} numbers for {self.name}, got {v.size}")
        return v

    def describe(self) -> str:
        """``name [p1, p2, ...]`` for messages."""
        return f"{self.name} [{', '.join(self.params)}]"


class BroadcastModel(CameraModel):
    """A model whose closed-form ``_formulas(v, P, jac)`` broadcast over parameters given per point
    (``v`` (P,) or (P, N)): the single-camera :meth:`_eval` and the stacked :meth:`_eval_rows` of
    several cameras in one pass both come from them."""

    @staticmethod
    @abstractmethod
    def _formulas(v: Array, P: Array, jac: bool
                  ) -> tuple[Array, Mask, Array | None, Array | None]:
        """The projection with parameters ``v`` (P,) or per point (P, N), as :meth:`_eval`."""

    def _eval(self, values: ArrayLike, X: ArrayLike, jac: bool
              ) -> tuple[Array, Mask, Array | None, Array | None]:
        return self._formulas(self.values_of(values), as_points(X), jac)

    def _eval_rows(self, values: list[Array], lengths: list[int], X: Array
                   ) -> tuple[Array, Mask, Array, Array]:
        uv, valid, JX, Jp = self._formulas(per_point(values, lengths), as_points(X), True)
        assert JX is not None and Jp is not None
        return uv, valid, JX, Jp


def per_point(values: list[Array], lengths: list[int]) -> Array:
    """The parameter vectors of consecutive runs repeated per point, as columns (P, N)."""
    V = np.asarray(values, dtype=float)
    out: Array = np.repeat(V.T, lengths, axis=1)         # contiguous rows: one per parameter
    return out


def as_points(X: ArrayLike) -> Array:
    """Points as a float array (N, 3); a single point (3,) becomes (1, 3)."""
    a = np.asarray(X, dtype=float)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {np.shape(X)}")
    return a


def as_pixels(uv: ArrayLike) -> Array:
    """Pixels as a float array (N, 2); a single pixel (2,) becomes (1, 2)."""
    a = np.asarray(uv, dtype=float)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"pixels must have shape (N, 2), got {np.shape(uv)}")
    return a


def normalize_rays(m: Array) -> Array:
    """Rows of (N, 3) divided by their norm (rows of zeros stay zero)."""
    n = np.linalg.norm(m, axis=1, keepdims=True)
    out: Array = m / np.where(n > 0, n, 1.0)
    return out


def bounds_of(*pairs: tuple[float, float]) -> tuple[Array, Array]:
    """(lower, upper) arrays (P,) from one (lo, hi) pair per parameter (helper for ``bounds``)."""
    lo = np.array([p[0] for p in pairs], dtype=float)
    hi = np.array([p[1] for p in pairs], dtype=float)
    return lo, hi


#: Bounds of focal lengths and principal point coordinates (px), as visgeom's.
FOCAL_BOUNDS = (1.0, 1e5)
CENTRE_BOUNDS = (1.0, 1e5)
