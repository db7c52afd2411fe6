"""Planar PnP for many boards at once: both poses of the infinitesimal plane-based method (IPPE,
Collins and Bartoli, IJCV 2014) of a stack of boards, in numpy.

The solve's initialisation poses every (camera, press) view of the board: thousands of 4-point
problems on a 16-camera night. ``cv2.solvePnPGeneric(..., SOLVEPNP_IPPE)`` one view at a time spends
most of its time in the call, not the arithmetic; here every view with the same number of points is
one stack of small matrices (tests/test_pnp.py compares the two).

For board points ``X`` on the plane z = 0 (centred on their centroid ``m``) and normalised image
points ``x`` (camera rays divided by z):

1. the homography ``H`` from the board plane to the image (DLT: the null vector of the 2n x 9
   system by SVD; for 4 points, exact, the 8 x 8 system with the last entry 1);
2. ``v``, the image of the centroid, and ``J``, the 2x2 Jacobian of the homography there;
3. with ``Rv`` a rotation taking the optical axis onto the ray through ``v`` and
   ``B = [I | -v] Rv[:, :2]``, ``A = B^-1 J`` is the top 2x2 block of the board's rotation (in the
   ray's frame) divided by the centroid's depth, so the depth is 1 / the largest singular value of
   ``A``; the third row of the rotation's first two columns is the rank-one factor of
   ``I - R22^T R22`` with either sign: the two poses, mirror images about the ray;
4. per pose the translation by linear least squares over all points
   (``x (r3 . X + tz) = r1 . X + tx`` and the same in y), then both sorted by their reprojection
   error, the smaller first.
"""

from __future__ import annotations

import numpy as np

from pixart_cli import geometry


def ippe(X: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both planar poses of each of N boards. ``X`` (N, n, 2 or 3) board points (z = 0), ``x``
    (N, n, 2) normalised image points, n >= 4. Returns ``T`` (N, 2, 4, 4), T_cam_board, and
    ``err`` (N, 2), the RMS reprojection error of each in normalised units; per board the pose of
    the smaller error first. A degenerate board (collinear points, a homography that is not finite)
    gives non-finite entries (callers drop them)."""
    X = np.asarray(X, dtype=float)[..., :2]
    x = np.asarray(x, dtype=float)
    N, n = X.shape[:2]
    if n < 4 or x.shape != (N, n, 2):
        raise ValueError(f"ippe: expected (N, n>=4, 2) points and image points, got {X.shape} and {x.shape}")
    m = X.mean(axis=1)                                               # (N, 2) centroid
    Xc = X - m[:, None, :]
    scale = np.sqrt(np.mean(np.sum(Xc * Xc, axis=2), axis=1))        # (N,) conditioning
    scale = np.where(scale > 0, scale, 1.0)
    P = Xc / scale[:, None, None]
    with np.errstate(all="ignore"):
        H = _homography(P, x)                                        # P -> x
        v = H[:, :2, 2] / H[:, 2:3, 2]                               # image of the centroid
        J = (H[:, :2, :2] - v[:, :, None] * H[:, None, 2, :2]) / H[:, 2, 2][:, None, None]
        J = J / scale[:, None, None]                                 # per metre of the board
        Rv = _ray_rotation(v)
        B = Rv[:, :2, :2] - v[:, :, None] * Rv[:, None, 2, :2]
        A = _solve_or_nan(B, J)
        f2 = np.sum(A * A, axis=(1, 2))                              # largest singular value of
        det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]      # the 2x2 A, closed form
        gamma = np.sqrt(0.5 * (f2 + np.sqrt(np.maximum(f2 * f2 - 4.0 * det * det, 0.0))))
        R22 = A / gamma[:, None, None]
        M = np.eye(2) - R22.transpose(0, 2, 1) @ R22
        b = np.stack([np.sqrt(np.maximum(M[:, 0, 0], 0.0)),
                      np.sqrt(np.maximum(M[:, 1, 1], 0.0))], axis=1)
        b[:, 1] *= np.where(M[:, 0, 1] < 0, -1.0, 1.0)
        T = np.zeros((N, 2, 4, 4))
        for k, sign in enumerate((1.0, -1.0)):
            c1 = np.concatenate([R22[:, :, 0], sign * b[:, :1]], axis=1)   # first two columns of
            c2 = np.concatenate([R22[:, :, 1], sign * b[:, 1:]], axis=1)   # the rotation, ray frame
            Q = np.stack([c1, c2, np.cross(c1, c2)], axis=2)
            R = Rv @ Q
            t = _translation(R, Xc, x)
            T[:, k, :3, :3] = R
            T[:, k, :3, 3] = t - np.einsum("nij,nj->ni", R[:, :, :2], m)
            T[:, k, 3, 3] = 1.0
        err = np.stack([_rms(T[:, k], X, x) for k in range(2)], axis=1)
    swap = err[:, 1] < err[:, 0]
    T[swap] = T[swap][:, ::-1]
    err[swap] = err[swap][:, ::-1]
    return T, err


def _homography(P: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(N, 3, 3) homographies mapping the plane points P (N, n, 2) to x (N, n, 2): the right
    singular vector of the DLT system with the smallest singular value."""
    N, n = P.shape[:2]
    one, zero = np.ones((N, n)), np.zeros((N, n))
    px, py, u, w = P[..., 0], P[..., 1], x[..., 0], x[..., 1]
    r1 = np.stack([px, py, one, zero, zero, zero, -u * px, -u * py, -u], axis=2)
    r2 = np.stack([zero, zero, zero, px, py, one, -w * px, -w * py, -w], axis=2)
    A = np.concatenate([r1, r2], axis=1)                             # (N, 2n, 9)
    A = np.where(np.isfinite(A), A, 0.0)
    if n == 4:   # exact: the 8x8 system with h33 = 1 (h33 is the centroid's image, never at infinity)
        h = _solve_or_nan(A[:, :, :8], -A[:, :, 8:])[:, :, 0]
        return np.concatenate([h, np.ones((N, 1))], axis=1).reshape(N, 3, 3)
    _, _, Vt = np.linalg.svd(A, full_matrices=True)
    return Vt[:, -1].reshape(N, 3, 3)


def _ray_rotation(v: np.ndarray) -> np.ndarray:
    """(N, 3, 3) the smallest rotations taking the optical axis (0, 0, 1) onto the rays (v, 1)."""
    d = np.concatenate([v, np.ones((len(v), 1))], axis=1)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    axis = np.stack([-d[:, 1], d[:, 0], np.zeros(len(d))], axis=1)   # z x d
    s = np.linalg.norm(axis, axis=1)
    ang = np.arctan2(s, d[:, 2])
    rv = np.where(s[:, None] > 0, axis / np.where(s > 0, s, 1.0)[:, None], 0.0) * ang[:, None]
    return geometry.rotvec_to_matrix(rv)


def _solve_or_nan(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``solve(A, b)`` of a stack; NaN where A is not finite or singular (no exception for one bad
    board among thousands)."""
    ok = np.all(np.isfinite(A), axis=(1, 2)) & np.all(np.isfinite(b), axis=tuple(range(1, b.ndim)))
    Ai = np.where(ok[:, None, None], A, np.eye(A.shape[1]))
    ok &= np.abs(np.linalg.det(Ai)) > 1e-12 * np.max(np.abs(Ai), axis=(1, 2)) ** A.shape[1]
    Ai = np.where(ok[:, None, None], Ai, np.eye(A.shape[1]))
    bi = np.where(ok.reshape((-1,) + (1,) * (b.ndim - 1)), b, 0.0)
    out = np.linalg.solve(Ai, bi)
    out[~ok] = np.nan
    return out


def _translation(R: np.ndarray, Xc: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(N, 3) least-squares translations of the centred points Xc (N, n, 2) under rotations R."""
    RX = Xc @ R[:, :, :2].transpose(0, 2, 1)                         # (N, n, 3)
    N, n = Xc.shape[:2]
    one, zero = np.ones((N, n)), np.zeros((N, n))
    Ax = np.stack([one, zero, -x[..., 0]], axis=2)
    Ay = np.stack([zero, one, -x[..., 1]], axis=2)
    A = np.concatenate([Ax, Ay], axis=1)                             # (N, 2n, 3)
    y = np.concatenate([x[..., 0] * RX[..., 2] - RX[..., 0], x[..., 1] * RX[..., 2] - RX[..., 1]], axis=1)
    AtA = A.transpose(0, 2, 1) @ A
    Aty = np.einsum("nki,nk->ni", A, y)
    return _solve_or_nan(AtA, Aty[..., None])[..., 0]


def _rms(T: np.ndarray, X: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(N,) RMS reprojection error of the poses T (N, 4, 4) in normalised image units."""
    Y = X @ T[:, :3, :2].transpose(0, 2, 1) + T[:, None, :3, 3]
    proj = Y[..., :2] / Y[..., 2:3]
    e = np.sqrt(np.mean(np.sum((proj - x) ** 2, axis=2), axis=1))
    return np.where(np.isfinite(e), e, np.inf)


def p3p(X: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every pose of each of N three-point views: Grunert's solution (as reviewed by Haralick et al.,
    IJCV 1994), in numpy. ``X`` (N, 3, 3) the points in their own frame, ``f`` (N, 3, 3) the rays
    to them in the camera (any length, in front). Returns ``T`` (N, 4, 4, 4), T_cam_X, and ``ok``
    (N, 4), which of the (at most 4) solutions exist, in increasing order of the third point's
    depth ratio; the others are NaN.

    With depths s_i along the unit rays and ``u = s2 / s1``, ``v = s3 / s1``, the three distances give
    ``u`` as a rational function of ``v`` and a quartic in ``v`` (its roots: the eigenvalues of the
    companion matrix). Each real root is polished by Newton's method on the three distance equations
    and the pose is the rigid motion taking the points onto ``s_i f_i`` (Kabsch)."""
    X = np.asarray(X, dtype=float)
    f = np.asarray(f, dtype=float)
    N = len(X)
    if X.shape != (N, 3, 3) or f.shape != (N, 3, 3):
        raise ValueError(f"p3p: expected (N, 3, 3) points and rays, got {X.shape} and {f.shape}")
    f = f / np.linalg.norm(f, axis=2, keepdims=True)
    ca = np.einsum("nj,nj->n", f[:, 1], f[:, 2])
    cb = np.einsum("nj,nj->n", f[:, 0], f[:, 2])
    cg = np.einsum("nj,nj->n", f[:, 0], f[:, 1])
    a2 = np.sum((X[:, 1] - X[:, 2]) ** 2, axis=1)
    b2 = np.sum((X[:, 0] - X[:, 2]) ** 2, axis=1)
    c2 = np.sum((X[:, 0] - X[:, 1]) ** 2, axis=1)
    with np.errstate(all="ignore"):
        k = (a2 - c2) / b2
        num = np.stack([1.0 + k, -2.0 * k * cb, k - 1.0], axis=1)     # u = num(v) / den(v),
        den = np.stack([2.0 * cg, -2.0 * ca], axis=1)                 # coefficients from v^0 up
        base = np.stack([np.ones(N), -2.0 * cb, np.ones(N)], axis=1)  # 1 + v^2 - 2 v cb
        # 1 + u^2 - 2 u cg = (c^2 / b^2)(1 + v^2 - 2 v cb), times den^2
        dd = _pmul(den, den)
        quart = (_pad(dd, 5) + _pmul(num, num) - 2.0 * cg[:, None] * _pad(_pmul(num, den), 5)
                 - (c2 / b2)[:, None] * _pmul(base, dd))
        lead = quart[:, 4]
        good = np.all(np.isfinite(quart), axis=1) & (np.abs(lead) > 1e-12 * np.max(np.abs(quart), axis=1))
        comp = np.zeros((N, 4, 4))
        comp[:, 1:, :3] = np.eye(3)
        comp[:, :, 3] = -np.where(good[:, None], quart[:, :4] / np.where(good, lead, 1.0)[:, None], 0.0)
        roots = np.linalg.eigvals(comp)                                # (N, 4)
        real = good[:, None] & (np.abs(roots.imag) <= 1e-6 * (1.0 + np.abs(roots.real)))
        v = np.where(real, roots.real, np.nan)
        v = np.sort(v, axis=1)                                        # NaN last
        u = _peval(num, v) / _peval(den, v)
        s1 = np.sqrt(b2[:, None] / (1.0 + v * v - 2.0 * v * cb[:, None]))
        s = np.stack([s1, u * s1, v * s1], axis=2)                    # (N, 4, 3) depths
        s = _polish(s, ca, cb, cg, a2, b2, c2)
        res = _distance_residuals(s, ca, cb, cg, a2, b2, c2)
        ok = (np.all(np.isfinite(s), axis=2) & np.all(s > 0, axis=2)
              & (np.max(np.abs(res), axis=2) <= 1e-8 * np.maximum(np.maximum(a2, b2), c2)[:, None]))
        Q = s[..., None] * f[:, None]                                 # (N, 4, 3, 3) camera points
        T = _kabsch(np.broadcast_to(X[:, None], Q.shape), np.where(ok[..., None, None], Q, 0.0))
    T[~ok] = np.nan
    return T, ok


def _pmul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Products of batched polynomials (coefficients from the constant up, (N, k) and (N, m))."""
    out = np.zeros((len(p), p.shape[1] + q.shape[1] - 1))
    for i in range(p.shape[1]):
        out[:, i:i + q.shape[1]] += p[:, i:i + 1] * q
    return out


def _pad(p: np.ndarray, n: int) -> np.ndarray:
    return np.concatenate([p, np.zeros((len(p), n - p.shape[1]))], axis=1)


def _peval(p: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Batched polynomials p (N, k) at x (N, m)."""
    out = np.zeros_like(x)
    for i in range(p.shape[1] - 1, -1, -1):
        out = out * x + p[:, i:i + 1]
    return out


def _distance_residuals(s: np.ndarray, ca: np.ndarray, cb: np.ndarray, cg: np.ndarray,
                        a2: np.ndarray, b2: np.ndarray, c2: np.ndarray) -> np.ndarray:
    """The law of cosines for the three sides at depths s (N, m, 3): (N, m, 3), zero at a solution."""
    s1, s2, s3 = s[..., 0], s[..., 1], s[..., 2]
    return np.stack([s2 * s2 + s3 * s3 - 2.0 * s2 * s3 * ca[:, None] - a2[:, None],
                     s1 * s1 + s3 * s3 - 2.0 * s1 * s3 * cb[:, None] - b2[:, None],
                     s1 * s1 + s2 * s2 - 2.0 * s1 * s2 * cg[:, None] - c2[:, None]], axis=2)


def _polish(s: np.ndarray, ca: np.ndarray, cb: np.ndarray, cg: np.ndarray,
            a2: np.ndarray, b2: np.ndarray, c2: np.ndarray, steps: int = 3) -> np.ndarray:
    """Newton's method on :func:`_distance_residuals` from depths s (N, m, 3) (a root of the quartic
    carries its rounding; a near-double root more)."""
    A, B, G = ca[:, None], cb[:, None], cg[:, None]
    for _ in range(steps):
        r = _distance_residuals(s, ca, cb, cg, a2, b2, c2)
        s1, s2, s3 = s[..., 0], s[..., 1], s[..., 2]
        zero = np.zeros_like(s1)
        J = np.stack([np.stack([zero, 2 * s2 - 2 * s3 * A, 2 * s3 - 2 * s2 * A], axis=-1),
                      np.stack([2 * s1 - 2 * s3 * B, zero, 2 * s3 - 2 * s1 * B], axis=-1),
                      np.stack([2 * s1 - 2 * s2 * G, 2 * s2 - 2 * s1 * G, zero], axis=-1)], axis=-2)
        fine = np.all(np.isfinite(J), axis=(-2, -1)) & (np.abs(np.linalg.det(np.where(
            np.isfinite(J), J, 0.0))) > 1e-300)
        Js = np.where(fine[..., None, None], J, np.eye(3))
        step = np.linalg.solve(Js, np.where(fine[..., None], r, 0.0)[..., None])[..., 0]
        s = s - step
    return s


def _kabsch(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """(..., 4, 4) rigid motions T with Q = R P + t, least squares, for point sets (..., n, 3)."""
    mp, mq = P.mean(axis=-2), Q.mean(axis=-2)
    H = np.einsum("...ki,...kj->...ij", P - mp[..., None, :], Q - mq[..., None, :])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("...ji,...kj->...ik", Vt, U)))   # det(V U^T)
    D = np.zeros(H.shape)
    D[..., 0, 0] = 1.0
    D[..., 1, 1] = 1.0
    D[..., 2, 2] = np.where(d == 0, 1.0, d)
    R = np.einsum("...ji,...jk,...lk->...il", Vt, D, U)                # V D U^T
    T = np.zeros(H.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = mq - np.einsum("...ij,...j->...i", R, mp)
    T[..., 3, 3] = 1.0
    return T
