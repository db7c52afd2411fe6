"""OpenCV's radial-tangential distortion of normalised coordinates, shared by radtan and mei.

``r^2 = x^2 + y^2``, ``R = 1 + k1 r^2 + k2 r^4 + k3 r^6``,
``xd = x R + 2 p1 x y + p2 (r^2 + 2 x^2)``, ``yd = y R + p1 (r^2 + 2 y^2) + 2 p2 x y``.

Domain: the distortion must be invertible, so a point is valid only where ``r^2`` is below the first
positive root of ``d(r R(r))/dr = 1 + 3 k1 s + 5 k2 s^2 + 7 k3 s^3`` (s = r^2, the fold of the
radial part) and the 2x2 Jacobian determinant is positive (tangential terms included).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from pixart_cli.cameras.base import Array, Mask

log = logging.getLogger(__name__)

#: Newton iterations and tolerance (normalised units; 1e-13 is ~1e-10 px at f = 1200).
MAX_ITER = 40
TOL = 1e-13


def _horner(c: list[float], x: float) -> float:
    """The polynomial with coefficients ``c`` (lowest degree first) at ``x``."""
    out = 0.0
    for a in reversed(c):
        out = out * x + a
    return out


def _bracketed_root(c: list[float], dc: list[float], lo: float, hi: float, flo: float) -> float:
    """The root of ``c`` in [lo, hi] where it changes sign (``flo`` its value at lo): Newton steps
    kept inside the shrinking bracket, bisection when a step leaves it (full precision in a few
    steps, at most ~110 for any bracket of doubles)."""
    x = 0.5 * (lo + hi)
    for _ in range(200):
        fx = _horner(c, x)
        if fx == 0.0:
            return x
        if (fx > 0) == (flo > 0):
            lo, flo = x, fx
        else:
            hi = x
        if hi - lo <= 4e-16 * max(abs(lo), abs(hi)):
            break
        d = _horner(dc, x)
        nx = x - fx / d if d != 0.0 else lo - 1.0
        if abs(nx - x) <= 2e-16 * abs(x) and lo <= nx <= hi:
            return nx
        x = nx if lo < nx < hi else 0.5 * (lo + hi)
    return 0.5 * (lo + hi)


def _real_roots(c: list[float], lo: float, hi: float) -> list[float]:
    """Sorted roots in (lo, hi) of the polynomial ``c`` (lowest degree first, leading coefficient
    non-zero) where it changes sign: between consecutive roots of its derivative (found the same
    way, degree by degree) it is monotonic, so each such interval holds at most one, bracketed.
    (A root where the polynomial touches zero without crossing is not reported.)"""
    n = len(c) - 1
    if n <= 0:
        return []
    if n == 1:
        r = -c[0] / c[1]
        return [r] if lo < r < hi else []
    if n == 2:
        disc = c[1] * c[1] - 4.0 * c[2] * c[0]
        if disc <= 0.0:      # no real root, or a double one (no sign change)
            return []
        q = -0.5 * (c[1] + math.copysign(math.sqrt(disc), c[1]))    # stable form
        pair = sorted([q / c[2], c[0] / q] if q != 0.0 else [0.0, -c[1] / c[2]])
        return [r for r in pair if lo < r < hi]
    dc = [k * a for k, a in enumerate(c)][1:]
    edges = [lo, *_real_roots(dc, lo, hi), hi]
    out: list[float] = []
    fa = _horner(c, edges[0])
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        fb = _horner(c, b)
        if fa == 0.0 and a > lo:
            out.append(a)
        elif (fa > 0) != (fb > 0) and fb != 0.0:
            out.append(_bracketed_root(c, dc, a, b, fa))
        fa = fb
    return out


def smallest_positive_root(coeffs_low_first: list[float]) -> float:
    """Smallest positive real root (where the sign changes) of a polynomial given lowest degree
    first (inf if none). Closed-form bracketing in scalar arithmetic (a few microseconds; the
    companion-matrix eigenvalues of ``np.roots`` cost tens of microseconds per call, and this runs
    once per camera in every projection)."""
    c = [float(a) for a in coeffs_low_first]
    while c and c[-1] == 0.0:
        c.pop()
    if len(c) <= 1:
        return float("inf")
    if not all(math.isfinite(a) for a in c):
        return float("nan")
    # every root lies within the Cauchy bound 1 + max |a_i / a_n|
    bound = 1.0 + max(abs(a / c[-1]) for a in c[:-1])
    roots = _real_roots(c, 0.0, bound * (1.0 + 1e-12))
    return roots[0] if roots else float("inf")


def radial_limit(k1: float, k2: float, k3: float) -> float:
    """Largest r^2 below which the radial distortion r R(r) is monotonic."""
    return smallest_positive_root([1.0, 3.0 * k1, 5.0 * k2, 7.0 * k3])


def distort(x: Array, y: Array, k: Array, jac: bool = True, jac_params: bool = True
            ) -> tuple[Array, Array, Array | None, Array | None]:
    """Distort normalised points.

    x, y: (N,); k: (k1, k2, k3, p1, p2), each a number or per point (5, N). Returns xd, yd (N,),
    and if ``jac`` the Jacobian with respect to (x, y) (N, 2, 2) and, if also ``jac_params``, with
    respect to (k1, k2, k3, p1, p2) (N, 2, 5) (else None). Both are views of (2, c, N) arrays
    (``J.transpose(1, 2, 0)`` is C-contiguous): written and read a row of N numbers at a time.
    """
    k = np.asarray(k, dtype=float)
    k1, k2, k3, p1, p2 = (float(a) for a in k) if k.ndim == 1 else k
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    R = 1.0 + k1 * r2 + k2 * r4 + k3 * r6
    xy = x * y
    xd = x * R + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x * x)
    yd = y * R + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * xy
    if not jac:
        return xd, yd, None, None
    dR = k1 + 2.0 * k2 * r2 + 3.0 * k3 * r4  # dR/d(r^2)
    n = len(x)
    # the Jacobians are built as (2, c, N) rows (contiguous writes) and returned as (N, 2, c) views
    Jn = np.empty((2, 2, n))
    off = 2.0 * xy * dR + 2.0 * p1 * x + 2.0 * p2 * y
    Jn[0, 0] = R + 2.0 * x * x * dR + 2.0 * p1 * y + 6.0 * p2 * x
    Jn[0, 1] = off
    Jn[1, 0] = off
    Jn[1, 1] = R + 2.0 * y * y * dR + 6.0 * p1 * y + 2.0 * p2 * x
    if not jac_params:
        return xd, yd, Jn.transpose(2, 0, 1), None
    Jk = np.empty((2, 5, n))
    Jk[0, 0] = x * r2
    Jk[0, 1] = x * r4
    Jk[0, 2] = x * r6
    Jk[0, 3] = 2.0 * xy
    Jk[0, 4] = r2 + 2.0 * x * x
    Jk[1, 0] = y * r2
    Jk[1, 1] = y * r4
    Jk[1, 2] = y * r6
    Jk[1, 3] = r2 + 2.0 * y * y
    Jk[1, 4] = 2.0 * xy
    return xd, yd, Jn.transpose(2, 0, 1), Jk.transpose(2, 0, 1)


def in_domain(x: Array, y: Array, Jn: Array, k: Array, s_max: float | Array | None = None
              ) -> Mask:
    """True where (x, y) lies inside the invertible region of the distortion (see module doc);
    ``s_max`` the fold (:func:`radial_limit`, per point or one number) when already known."""
    if s_max is None:
        s_max = radial_limit(float(k[0]), float(k[1]), float(k[2]))
    det = Jn[:, 0, 0] * Jn[:, 1, 1] - Jn[:, 0, 1] * Jn[:, 1, 0]
    ok: Mask = (x * x + y * y < s_max) & (det > 0)
    return ok


def undistort(xd: Array, yd: Array, k: Array) -> tuple[Array, Array, Mask]:
    """Invert :func:`distort` by vectorised Newton iterations started at the distorted point.

    Returns x, y (N,) and a mask: converged (residual below TOL, relative to 1 + |xd|) and inside
    the domain. Non-converged points are flagged invalid.
    """
    x = xd.copy()
    y = yd.copy()
    finite = np.isfinite(xd) & np.isfinite(yd)
    x[~finite] = 0.0
    y[~finite] = 0.0
    scale = 1.0 + np.hypot(np.where(finite, xd, 0.0), np.where(finite, yd, 0.0))
    active = finite.copy()
    for _ in range(MAX_ITER):
        if not active.any():
            break
        idx = np.nonzero(active)[0]
        xa, ya = x[idx], y[idx]
        fx, fy, Jn, _ = distort(xa, ya, k, jac_params=False)
        assert Jn is not None
        ex, ey = fx - xd[idx], fy - yd[idx]
        done = np.hypot(ex, ey) <= TOL * scale[idx]
        a, b, c, d = Jn[:, 0, 0], Jn[:, 0, 1], Jn[:, 1, 0], Jn[:, 1, 1]
        det = a * d - b * c
        bad = ~(np.abs(det) > 1e-12)
        dets = np.where(bad, 1.0, det)
        step_x = (d * ex - b * ey) / dets
        step_y = (-c * ex + a * ey) / dets
        upd = ~done & ~bad
        x[idx[upd]] = xa[upd] - step_x[upd]
        y[idx[upd]] = ya[upd] - step_y[upd]
        # stop points that converged, are singular or ran away
        runaway = ~np.isfinite(x[idx]) | ~np.isfinite(y[idx]) | (np.hypot(x[idx], y[idx]) > 1e6)
        active[idx[done | bad | runaway]] = False
    x = np.where(np.isfinite(x), x, 0.0)
    y = np.where(np.isfinite(y), y, 0.0)
    fx, fy, Jn, _ = distort(x, y, k, jac_params=False)
    assert Jn is not None
    converged = finite & (np.hypot(fx - xd, fy - yd) <= 10 * TOL * scale)
    valid: Mask = converged & in_domain(x, y, Jn, k)
    return x, y, valid
