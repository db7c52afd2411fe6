"""One way to compare floats across machines, with the tolerance stated in units that mean something.

In the spirit of mrcal's test helper ``confirm_equal(x, xref, eps=..., relative=..., worstcase=...)``
(not a copy: the semantics here are this project's own):

* ``sigma=s`` -- the error is measured in units of a reported standard deviation: ``|got - want| / s``.
  A golden solve result may move by a small fraction of its own sigma between machines (another BLAS
  kernel, thread count or CPU reorders sums; the solver stops on a relative cost decrease, so weakly
  determined parameters are defined only to ~1e-8 relative), never by a visible fraction of it.
* ``relative=True`` -- the error is ``|got - want| / max(|want|, floor)``: for costs, RMS values and
  averages that go through sqrt or reductions, where the last few ulps depend on summation order.
* neither -- absolute error in the values' own unit (state the unit at the call site).

``worstcase=True`` (the default) bounds the largest error; ``worstcase=False`` bounds the RMS of the
errors, for ensembles where one element may legitimately sit further out.

Every comparison raises an AssertionError naming the worst element (index or JSON path), the values and
the error in the stated unit, so a failure on another machine says how far off it was, not just "differs".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np


def _as_array(x: Any) -> np.ndarray:
    return np.asarray(x, dtype=float).ravel()


def confirm_equal(got: Any, want: Any, *, eps: float, sigma: Any = None, relative: bool = False,
                  floor: float = 1e-300, worstcase: bool = True, what: str = "value") -> float:
    """Assert ``got`` equals ``want`` within ``eps`` in the stated unit; return the error found.

    ``sigma`` (scalar or one per element) turns the error into sigmas; elements whose sigma is None/nan
    (a held parameter) must match to ``eps`` relative instead, since nothing can move them but rounding.
    """
    g, w = _as_array(got), _as_array(want)
    assert g.shape == w.shape, f"{what}: {g.size} values, expected {w.size}"
    assert np.array_equal(np.isnan(g), np.isnan(w)), f"{what}: nan in different places: {g} vs {w}"
    ok = ~np.isnan(w)
    diff = np.where(ok, np.abs(g - w), 0.0)
    if sigma is not None:
        s = np.broadcast_to(np.asarray([np.nan if v is None else v for v in np.ravel(sigma)]
                                       if isinstance(sigma, Sequence | np.ndarray) else sigma,
                                       dtype=float), w.shape)
        held = ~np.isfinite(s) | (s <= 0)
        scale = np.where(held, np.maximum(np.abs(w), floor), s)
        unit = "sigma"
    elif relative:
        scale = np.maximum(np.abs(w), floor)
        unit = "relative"
    else:
        scale = np.ones_like(w)
        unit = "absolute"
    err = np.where(ok, diff / np.where(ok, scale, 1.0), 0.0)
    if worstcase:
        found = float(err.max()) if err.size else 0.0
    else:
        found = float(math.sqrt(np.mean(err**2))) if err.size else 0.0
    if not found <= eps:
        i = int(np.argmax(err))
        kind = "worst" if worstcase else "rms"
        raise AssertionError(
            f"{what}: {kind} error {found:.3g} {unit} > eps {eps:g} {unit} "
            f"(element {i}: got {float(g[i])!r}, want {float(w[i])!r}, |diff| {float(diff[i]):.3g})")
    return found


def _walk(got: Any, want: Any, path: str, out: list[tuple[str, float, float]]) -> None:
    """Collect (path, got, want) for every float leaf; assert everything else is equal exactly."""
    if isinstance(want, dict):
        assert isinstance(got, dict), f"{path}: got {type(got).__name__}, want an object"
        assert sorted(got) == sorted(want), f"{path}: keys {sorted(got)} vs {sorted(want)}"
        for k in want:
            _walk(got[k], want[k], f"{path}.{k}", out)
    elif isinstance(want, list):
        assert isinstance(got, list), f"{path}: got {type(got).__name__}, want a list"
        assert len(got) == len(want), f"{path}: {len(got)} items, want {len(want)}"
        for i, (a, b) in enumerate(zip(got, want, strict=True)):
            _walk(a, b, f"{path}[{i}]", out)
    elif isinstance(want, float) and not isinstance(want, bool):
        assert isinstance(got, int | float) and not isinstance(got, bool), f"{path}: got {got!r}, want {want!r}"
        out.append((path, float(got), want))
    else:
        # strings, ints (counts, ids, indices), bools, None: exactly.
        assert got == want and type(got) is type(want), f"{path}: got {got!r}, want {want!r} (exact)"


def confirm_tree_equal(got: Any, want: Any, *, eps: float, floor: float = 1e-9,
                       what: str = "$") -> float:
    """Two JSON documents are equal: structure, strings, counts and flags exactly, every float to ``eps``
    relative (``floor`` is the absolute scale below which a value counts as zero, in its own unit).

    Returns the worst relative error found, for the test to print or assert on."""
    leaves: list[tuple[str, float, float]] = []
    _walk(got, want, what, leaves)
    worst, where = 0.0, ""
    for path, g, w in leaves:
        if math.isnan(w):
            assert math.isnan(g), f"{path}: got {g!r}, want nan"
            continue
        err = abs(g - w) / max(abs(w), floor)
        if err > worst:
            worst, where = err, f"{path}: got {g!r}, want {w!r}"
    assert worst <= eps, f"worst relative error {worst:.3g} > eps {eps:g} at {where}"
    return worst


def rotation_angle_between(r_got: Any, r_want: Any) -> np.ndarray:
    """Rotation vector (rad) of R_want^T R_got, in the want frame: the per-axis rotation error."""
    a, b = np.asarray(r_got, dtype=float), np.asarray(r_want, dtype=float)
    d = b.T @ a
    cos = np.clip((np.trace(d) - 1.0) / 2.0, -1.0, 1.0)
    axis = np.array([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0], d[1, 0] - d[0, 1]]) / 2.0
    sin = float(np.linalg.norm(axis))
    angle = math.atan2(sin, cos)
    if sin < 1e-300:
        return axis  # small-angle limit: the skew part is the rotation vector
    return axis / sin * angle
