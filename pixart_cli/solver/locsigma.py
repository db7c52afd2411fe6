"""Predicted localisation uncertainty of an LED at a known height (issue 14, docs/plan.md).

One camera localises an LED at height ``h`` where its pixel's ray meets the plane z = h. An error
``d theta`` of the calibration (the camera's intrinsics and its pose ``T_ref_cam``, left
perturbation ``t <- t + dt``, ``R <- Exp(dr) R`` in reference axes, as the solver's covariance)
moves that point on the plane by ``J d theta``; a pixel error ``d uv`` by ``J_uv d uv``. With the
calibration covariance ``C`` (gauge-free: the common x, y, yaw of the whole rig removed, which the
floor cannot fix) and a pixel noise ``s`` px per coordinate:

    Sigma_xy = J C J^T + s^2 J_uv J_uv^T,    sigma = sqrt(trace Sigma_xy)   (RMS horizontal error)

A camera pair triangulates the LED (the point closest to both rays, height free); its Jacobians are
taken the same way over both cameras' parameters. :func:`plane_jacobians` and :func:`pair_jacobians`
are central differences of the exact unprojection (no linearised camera model), vectorised over the
points: the definition. The maps (:func:`height_map`) use exact derivatives instead, equal to those
to the differences' own truncation error: the unit ray's from the model's projection Jacobians at the
ray (implicit function, :func:`_ray_bank`), chained with those of the plane hit and of the closest
point (:func:`_plane_partials`, :func:`_closest_partials`), stacked per camera and per pair.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pixart_cli import cameras, geometry

Array = np.ndarray


@dataclass
class LocCamera:
    """One camera as the localisation sees it: model name, intrinsics (P,), T_ref_cam (4, 4),
    image size (px), and ``free`` (P,) bool: intrinsics the covariance covers."""

    name: str
    model: str
    values: Array
    T: Array
    width: int
    height: int

    @property
    def n(self) -> int:
        """Parameters per camera in a covariance block: intrinsics then the pose (6)."""
        return len(self.values) + 6


def _perturbed(cam: LocCamera, k: int, step: float) -> tuple[Array, Array]:
    """(values, T) of ``cam`` with parameter ``k`` (intrinsics, then dt, dr) moved by ``step``."""
    v, T = cam.values.copy(), cam.T.copy()
    P = len(v)
    if k < P:
        v[k] += step
    elif k < P + 3:
        T[k - P, 3] += step
    else:
        dr = np.zeros(3)
        dr[k - P - 3] = step
        T[:3, :3] = geometry.rotvec_to_matrix(dr) @ T[:3, :3]
    return v, T


def _steps(cam: LocCamera) -> Array:
    return np.r_[1e-5 * np.maximum(np.abs(cam.values), 1.0), np.full(3, 1e-5), np.full(3, 1e-6)]


def project(cam: LocCamera, X: Array) -> tuple[Array, Array]:
    """Pixels (N, 2) of reference-frame points X (N, 3) and a mask: projectable, in the image."""
    T_cam_ref = geometry.invert(cam.T)
    Xc = X @ T_cam_ref[:3, :3].T + T_cam_ref[:3, 3]
    uv, ok = cameras.get(cam.model).project(cam.values, Xc)
    ok &= (Xc[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= cam.width - 1)
    ok &= (uv[:, 1] >= 0) & (uv[:, 1] <= cam.height - 1)
    return uv, ok


def rays(model: str, values: Array, T: Array, uv: Array) -> tuple[Array, Array]:
    """Reference-frame ray centre (3,) and unit directions (N, 3) of pixels uv (N, 2)."""
    d, _ = cameras.get(model).unproject(values, uv)
    return T[:3, 3], d @ T[:3, :3].T


def _plane(c: Array, d: Array, h: float) -> Array:
    s = (h - c[2]) / np.where(np.abs(d[:, 2]) > 1e-12, d[:, 2], 1e-12)
    return c[:2] + s[:, None] * d[:, :2]


def plane_jacobians(cam: LocCamera, uv: Array, h: float) -> tuple[Array, Array]:
    """d(x, y)/d(theta) (N, 2, P+6) and d(x, y)/d(uv) (N, 2, 2) of the plane hit at height h."""
    N = len(uv)
    J = np.zeros((N, 2, cam.n))
    for k, e in enumerate(_steps(cam)):
        vp, Tp = _perturbed(cam, k, e)
        vm, Tm = _perturbed(cam, k, -e)
        J[:, :, k] = (_plane(*rays(cam.model, vp, Tp, uv), h) - _plane(*rays(cam.model, vm, Tm, uv), h)) / (2 * e)
    Ju = np.zeros((N, 2, 2))
    for a in range(2):
        du = np.zeros(2)
        du[a] = 1e-3
        hp = _plane(*rays(cam.model, cam.values, cam.T, uv + du), h)
        hm = _plane(*rays(cam.model, cam.values, cam.T, uv - du), h)
        Ju[:, :, a] = (hp - hm) / 2e-3
    return J, Ju


def _closest(c1: Array, d1: Array, c2: Array, d2: Array) -> Array:
    """x, y (N, 2) of the midpoint of closest approach of rays (c1, d1[n]) and (c2, d2[n])."""
    w = c1 - c2
    b = np.einsum("ij,ij->i", d1, d2)
    dd, e = d1 @ w, d2 @ w
    den = np.maximum(1.0 - b * b, 1e-12)
    s = (b * e - dd) / den
    t = (e - b * dd) / den
    return 0.5 * ((c1 + s[:, None] * d1) + (c2 + t[:, None] * d2))[:, :2]


def pair_jacobians(a: LocCamera, b: LocCamera, uva: Array, uvb: Array) -> tuple[Array, Array]:
    """d(x, y)/d(theta_a, theta_b) (N, 2, na+nb) and d(x, y)/d(uv_a, uv_b) (N, 2, 4) of the
    triangulated point."""
    N = len(uva)
    J = np.zeros((N, 2, a.n + b.n))
    ra, rb = rays(a.model, a.values, a.T, uva), rays(b.model, b.values, b.T, uvb)
    for k, e in enumerate(_steps(a)):
        p = _closest(*rays(a.model, *_perturbed(a, k, e), uva), *rb)
        m = _closest(*rays(a.model, *_perturbed(a, k, -e), uva), *rb)
        J[:, :, k] = (p - m) / (2 * e)
    for k, e in enumerate(_steps(b)):
        p = _closest(*ra, *rays(b.model, *_perturbed(b, k, e), uvb))
        m = _closest(*ra, *rays(b.model, *_perturbed(b, k, -e), uvb))
        J[:, :, a.n + k] = (p - m) / (2 * e)
    Ju = np.zeros((N, 2, 4))
    for j in range(4):
        du = np.zeros(2)
        du[j % 2] = 1e-3
        if j < 2:
            p = _closest(*rays(a.model, a.values, a.T, uva + du), *rb)
            m = _closest(*rays(a.model, a.values, a.T, uva - du), *rb)
        else:
            p = _closest(*ra, *rays(b.model, b.values, b.T, uvb + du))
            m = _closest(*ra, *rays(b.model, b.values, b.T, uvb - du))
        Ju[:, :, j] = (p - m) / 2e-3
    return J, Ju


def sigma_mm(J: Array, C: Array, Ju: Array | None = None, noise_px: float = 0.0) -> Array:
    """RMS horizontal error (N,) mm: sqrt(trace(J C J^T + s^2 Ju Ju^T))."""
    v = np.einsum("nak,kl,nal->n", J, C, J)
    if Ju is not None and noise_px > 0:
        v = v + noise_px ** 2 * np.einsum("nak,nak->n", Ju, Ju)
    return 1000.0 * np.sqrt(np.clip(v, 0.0, None))


def offsets(cams: list[LocCamera]) -> list[int]:
    """Start of each camera's block (intrinsics, pose) in the joint covariance."""
    out, k = [], 0
    for c in cams:
        out.append(k)
        k += c.n
    return out


def floor_grid(cams: list[LocCamera], h: float, step_m: float) -> Array:
    """Grid points (G, 3) at height h over the bounding box of the cameras' footprints."""
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    for c in cams:
        w, ht = c.width - 1, c.height - 1
        uv = np.array([[0, 0], [w, 0], [w, ht], [0, ht], [w / 2, 0], [w, ht / 2], [w / 2, ht], [0, ht / 2]],
                      dtype=float)
        hit = _plane(*rays(c.model, c.values, c.T, uv), h)
        lo, hi = np.minimum(lo, hit.min(0)), np.maximum(hi, hit.max(0))
    xs = np.arange(lo[0], hi[0] + step_m / 2, step_m)
    ys = np.arange(lo[1], hi[1] + step_m / 2, step_m)
    gx, gy = np.meshgrid(xs, ys)
    return np.c_[gx.ravel(), gy.ravel(), np.full(gx.size, h)]


@dataclass
class HeightMap:
    """Sigmas over the grid at one height: ``grid`` (G, 3); ``single`` (C, G) mm per camera (nan
    where unseen), ``pair`` (G,) mm of the best pair (nan where fewer than two cameras see it)."""

    height_m: float
    grid: Array
    single: Array
    pair: Array


def _rigid2(xy: Array, centre: Array) -> Array:
    """(N, 2, 3) how points xy (N, 2) move under a small x, y, yaw motion about ``centre``."""
    B = np.zeros((len(xy), 2, 3))
    B[:, 0, 0] = B[:, 1, 1] = 1.0
    B[:, 0, 2] = -(xy[:, 1] - centre[1])
    B[:, 1, 2] = xy[:, 0] - centre[0]
    return B


def aligned_jacobians(cams: list[LocCamera], grid: Array, h: float
                      ) -> tuple[list[tuple[Array, Array, Array]], Array, Array]:
    """Per camera (mask (G,), J (M, 2, n) over the joint layout, Ju (M, 2, 2)) of the plane hits
    of the grid points it sees, after removing the best x, y, yaw alignment of all those hits
    (pooled, equal weights) to the truth; and (M_align (3, n), centre (2,)) to align other points."""
    off = offsets(cams)
    n = off[-1] + cams[-1].n
    parts = []
    for i, c in enumerate(cams):
        uv, ok = project(c, grid)
        J = np.zeros((int(ok.sum()), 2, n))
        Ju = np.zeros((int(ok.sum()), 2, 2))
        if ok.any():
            Jc, Ju = plane_jacobians(c, uv[ok], h)
            J[:, :, off[i]:off[i] + c.n] = Jc
        parts.append((ok, J, Ju))
    allxy = np.concatenate([grid[ok, :2] for ok, _, _ in parts])
    centre = allxy.mean(0) if len(allxy) else np.zeros(2)
    B = _rigid2(allxy, centre).reshape(-1, 3)
    Jall = np.concatenate([J for _, J, _ in parts]).reshape(-1, n)
    M = np.linalg.lstsq(B.T @ B, B.T @ Jall, rcond=None)[0] if len(B) else np.zeros((3, n))
    out = []
    for ok, J, Ju in parts:
        out.append((ok, J - _rigid2(grid[ok, :2], centre) @ M, Ju))
    return out, M, centre


def align_point_jacobian(J: Array, xy: Array, M: Array, centre: Array) -> Array:
    """J (N, 2, n) of points xy (N, 2) after the alignment ``M`` of :func:`aligned_jacobians`."""
    return J - _rigid2(xy, centre) @ M


@dataclass
class _Rays:
    """One camera's rays through the grid points it sees and their derivatives: ``ok`` (G,) the
    grid points seen, ``uv`` (M, 2) their pixels, ``c``, ``d`` the centre (3,) and unit directions
    (M, 3) at the solution, ``K`` the camera's parameter count (intrinsics, dt, dr); ``dc`` (3, K)
    and ``dd`` (M, 3, K + 2) the derivatives of the centre and of the directions by the
    parameters, then by u and v (px). Shared by the plane hits and every pair."""

    ok: Array
    uv: Array
    c: Array
    d: Array
    K: int
    dc: Array
    dd: Array


def _ray_bank(cam: LocCamera, grid: Array) -> _Rays:
    """:class:`_Rays` of ``cam`` over ``grid``. A unit ray ``d`` through pixel ``uv`` satisfies
    ``project(theta, d) = uv``; differentiating, ``J_X d' = -J_theta`` (and ``J_X d' = duv`` for a
    pixel step) with ``d' . d = 0``, and since a central projection is blind along the ray
    (``J_X d = 0``) the solution is ``d' = pinv(J_X) (-J_theta)``: the derivatives of the exact
    unprojection from the model's projection Jacobians at the ray, without unprojecting once per
    parameter (equal to its central differences to their truncation error). A pose step moves the
    centre (dt) or turns the ray in reference axes (dr: ``e_j x d``)."""
    model = cameras.get(cam.model)
    uv_all, ok = project(cam, grid)
    uv = uv_all[ok]
    P = len(cam.values)
    R = cam.T[:3, :3]
    d_cam, _ = model.unproject(cam.values, uv)
    c0, d0 = cam.T[:3, 3], d_cam @ R.T
    K = cam.n
    _, _, JX, Jp = model.project_jacobian(cam.values, d_cam)
    a, b = JX[:, 0], JX[:, 1]   # pinv(J_X) = J_X^T (J_X J_X^T)^-1 with the 2x2 inverse written out
    g00, g01, g11 = np.einsum("ij,ij->i", a, a), np.einsum("ij,ij->i", a, b), np.einsum("ij,ij->i", b, b)
    det = g00 * g11 - g01 * g01
    det = np.where(det != 0, det, 1.0)
    i00, i01, i11 = (g11 / det)[:, None], (-g01 / det)[:, None], (g00 / det)[:, None]
    pinv = np.empty((len(uv), 3, 2))
    pinv[:, :, 0] = a * i00 + b * i01
    pinv[:, :, 1] = a * i01 + b * i11
    Rp = R @ pinv   # (M, 3, 2), into reference axes (R pinv Jp = R dd's columns)
    dd = np.zeros((len(uv), 3, K + 2))
    dd[:, :, :P] = -(Rp @ Jp)
    dd[:, :, K:] = Rp
    x, y, z = d0[:, 0], d0[:, 1], d0[:, 2]   # R <- Exp(dr) R: d <- d + dr x d
    dd[:, 1, P + 3], dd[:, 2, P + 3] = -z, y
    dd[:, 0, P + 4], dd[:, 2, P + 4] = z, -x
    dd[:, 0, P + 5], dd[:, 1, P + 5] = -y, x
    dc = np.zeros((3, K))
    dc[:, P:P + 3] = np.eye(3)
    return _Rays(ok, uv, c0, d0, K, dc, dd)


def _plane_partials(c: Array, d: Array, h: float) -> tuple[Array, Array]:
    """d(x, y)/d(d), d(c), each (N, 2, 3), of :func:`_plane` (the hit of rays (c, d[n]) on the
    plane z = h): its exact derivative."""
    dz = d[:, 2]
    live = np.abs(dz) > 1e-12
    den = np.where(live, dz, 1e-12)
    s = (h - c[2]) / den
    X_d = np.zeros((len(d), 2, 3))
    X_d[:, 0, 0] = X_d[:, 1, 1] = s
    X_d[:, :, 2] = np.where(live, -s / den, 0.0)[:, None] * d[:, :2]
    X_c = np.zeros((len(d), 2, 3))
    X_c[:, 0, 0] = X_c[:, 1, 1] = 1.0
    X_c[:, :, 2] = -d[:, :2] / den[:, None]
    return X_d, X_c


def _plane_from(r: _Rays, h: float) -> tuple[Array, Array]:
    """:func:`plane_jacobians` from the ray bank ``r``: the exact derivative of the plane hit
    (:func:`_plane_partials`) times the central differences of the rays (the chain rule; equal to
    the central differences of the hit to their truncation error, ~1e-9 relative)."""
    K = r.K
    X_d, X_c = _plane_partials(r.c, r.d, h)
    G = X_d @ r.dd   # (M, 2, K + 2): parameters, then u, v
    J = np.empty((len(G), 2, K))
    _add_centre(J, G, X_c, K)
    return J, G[:, :, K:]


def _add_centre(J: Array, G: Array, X_c: Array, K: int, at: int = 0) -> None:
    """``J[:, :, at:at + K] = G[:, :, :K] + X_c @ dc`` for a ray bank's ``dc`` (the centre moves
    by the pose's dt alone: the identity in the columns K - 6 .. K - 3, zero elsewhere), without
    the product: X_c added into those three columns (the same sums, bit for bit)."""
    J[:, :, at:at + K] = G[:, :, :K]
    J[:, :, at + K - 6:at + K - 3] += X_c


def _closest_partials(c1: Array, d1: Array, c2: Array, d2: Array) -> tuple[Array, Array, Array, Array]:
    """d(x, y)/d(d1), d(c1), d(d2), d(c2), each (N, 2, 3), of :func:`_closest` (rays (c1, d1[n]),
    (c2, d2[n])): its exact derivative, the same formula differentiated. The partials of s and t
    by b, e and dd (the dot products of the rays and of w = c1 - c2) are chained into the nine
    vectors d(s, t)/d(d1, d2, c1) by one small product with [d1, d2, w], and those into the (x, y)
    partials by one with [d1, d2] / 2 (products in place of the terms' broadcast sums: equal to
    them to rounding, ~1e-15 relative)."""
    w = c1 - c2
    b = np.einsum("ij,ij->i", d1, d2)
    dd, e = d1 @ w, d2 @ w
    q = 1.0 - b * b
    den = np.maximum(q, 1e-12)
    s = (b * e - dd) / den
    t = (e - b * dd) / den
    gden = np.where(q > 1e-12, -2.0 * b, 0.0)   # d(den)/d(b); 0 where clamped
    N = len(b)
    co = np.zeros((N, 2, 3, 3))   # (s, t) x by (d1, d2, c1) x along (d1, d2, w)
    co[:, 0, 0, 1] = co[:, 0, 1, 0] = (e - s * gden) / den     # ds/db
    co[:, 0, 0, 2] = co[:, 0, 2, 0] = -1.0 / den               # ds/d(dd)
    co[:, 0, 1, 2] = co[:, 0, 2, 1] = b / den                  # ds/de
    co[:, 1, 0, 1] = co[:, 1, 1, 0] = (-dd - t * gden) / den   # dt/db
    co[:, 1, 0, 2] = co[:, 1, 2, 0] = -b / den                 # dt/d(dd)
    co[:, 1, 1, 2] = co[:, 1, 2, 1] = 1.0 / den                # dt/de
    V = np.empty((N, 3, 3))
    V[:, 0], V[:, 1], V[:, 2] = d1, d2, w
    D = (co.reshape(N, 6, 3) @ V).reshape(N, 2, 9)   # d s, d t by d1, d2, c1 (3 each)
    A = np.empty((N, 2, 2))
    A[:, :, 0], A[:, :, 1] = 0.5 * d1[:, :2], 0.5 * d2[:, :2]
    X = A @ D   # (N, 2, 9): X_d1, X_d2, X_c1 but their identity terms
    hs, ht = 0.5 * s, 0.5 * t
    X[:, 0, 0] += hs
    X[:, 1, 1] += hs
    X[:, 0, 3] += ht
    X[:, 1, 4] += ht
    X_c2 = -X[:, :, 6:]
    X_c2[:, 0, 0] += 0.5
    X_c2[:, 1, 1] += 0.5
    X[:, 0, 6] += 0.5
    X[:, 1, 7] += 0.5
    return (np.ascontiguousarray(X[:, :, 0:3]), np.ascontiguousarray(X[:, :, 6:9]),
            np.ascontiguousarray(X[:, :, 3:6]), X_c2)


def _pair_from(ra: _Rays, ma: Array, rb: _Rays, mb: Array, uv: bool = True) -> tuple[Array, Array]:
    """:func:`pair_jacobians` from the ray banks of both cameras at their rays ``ma``, ``mb`` (the
    same points, same order): the exact derivative of the closest point
    (:func:`_closest_partials`) times the central differences of each camera's rays (the chain
    rule; equal to the central differences of the closest point to their truncation error, ~1e-9
    relative). ``uv`` False: the pixel Jacobian left empty, (N, 2, 0) (no pixel noise to add)."""
    X_d1, X_c1, X_d2, X_c2 = _closest_partials(ra.c, ra.d[ma], rb.c, rb.d[mb])
    Ka, Kb = ra.K, rb.K
    Ga, Gb = X_d1 @ ra.dd[ma], X_d2 @ rb.dd[mb]   # (N, 2, K + 2): parameters, then u, v
    J = np.empty((len(Ga), 2, Ka + Kb))
    _add_centre(J, Ga, X_c1, Ka)
    _add_centre(J, Gb, X_c2, Kb, Ka)
    if not uv:
        return J, np.zeros((len(Ga), 2, 0))
    return J, np.concatenate([Ga[:, :, Ka:], Gb[:, :, Kb:]], axis=2)


@dataclass
class _Align:
    """The x, y, yaw alignment of :func:`aligned_jacobians` as it enters a variance: ``M`` (3, n),
    ``centre`` (2,), ``CM`` = C M^T (n, 3), ``MCM`` = M C M^T (3, 3)."""

    M: Array
    centre: Array
    CM: Array
    MCM: Array


def _variance(Jc: Array, idx: Array, C: Array, xy: Array | None = None, al: _Align | None = None
              ) -> Array:
    """trace(J C J^T) per point (N,) for J (N, 2, n) that is ``Jc`` (N, 2, k) in the columns
    ``idx`` of the joint layout, minus B M when aligned (B = :func:`_rigid2` of the points ``xy``
    (N, 2) about ``al.centre``); without forming J: Jc C_ii Jc^T - 2 Jc (C M^T)_i B^T +
    B (M C M^T) B^T, as one quadratic form of the rows z = [Jc, B] with Q = [[C_ii, -(C M^T)_i],
    [-(C M^T)_i^T, M C M^T]] (the same terms summed in another order: equal to the three apart,
    :func:`_variance_terms`, to rounding, 1e-12 relative where the alignment cancels most of the
    variance; tests/test_solve_edges_speed.py)."""
    N, _, k = Jc.shape
    Cii = C[idx[:, None], idx]
    if xy is None or al is None:
        J2 = Jc.reshape(-1, k)
        v = np.einsum("ij,ij->i", J2 @ Cii, J2)
    else:
        Q = np.empty((k + 3, k + 3))
        Q[:k, :k] = Cii
        Q[:k, k:] = -al.CM[idx]
        Q[k:, :k] = Q[:k, k:].T
        Q[k:, k:] = al.MCM
        z = np.zeros((N, 2, k + 3))
        z[:, :, :k] = Jc
        z[:, 0, k] = z[:, 1, k + 1] = 1.0   # B of _rigid2, written in place
        z[:, 0, k + 2] = al.centre[1] - xy[:, 1]
        z[:, 1, k + 2] = xy[:, 0] - al.centre[0]
        z2 = z.reshape(-1, k + 3)
        v = np.einsum("ij,ij->i", z2 @ Q, z2)
    out: Array = v.reshape(N, 2).sum(axis=1)
    return out


def _variance_terms(Jc: Array, idx: Array, C: Array, xy: Array | None = None, al: _Align | None = None
                    ) -> Array:
    """:func:`_variance` as its three terms apart (the reference of its quadratic form)."""
    N, _, k = Jc.shape
    J2 = Jc.reshape(-1, k)
    v = np.sum((J2 @ C[np.ix_(idx, idx)]) * J2, axis=1)
    if xy is not None and al is not None:
        B2 = _rigid2(xy, al.centre).reshape(-1, 3)
        v = v - 2.0 * np.sum((J2 @ al.CM[idx]) * B2, axis=1) + np.sum((B2 @ al.MCM) * B2, axis=1)
    out: Array = v.reshape(N, 2).sum(axis=1)
    return out


def _sigma(v: Array, Ju: Array, noise_px: float) -> Array:
    """:func:`sigma_mm` from the calibration variance ``v`` (N,) and the pixel Jacobian."""
    if noise_px > 0:
        v = v + noise_px ** 2 * np.einsum("nak,nak->n", Ju, Ju)
    out: Array = 1000.0 * np.sqrt(np.clip(v, 0.0, None))
    return out


def height_map(cams: list[LocCamera], C: Array, h: float, step_m: float = 0.05,
               noise_px: float = 0.0, pairs: bool = True, align: bool = True) -> HeightMap:
    """The sigma map at height h for the joint covariance ``C`` (layout of ``offsets``). ``align``:
    errors after the best x, y, yaw alignment of the single-camera hits over the seen floor (the
    motions the floor cannot fix); otherwise ``C`` must already be gauge-free.

    The figures of :func:`aligned_jacobians`, :func:`pair_jacobians` and :func:`sigma_mm` (to the
    truncation error of their central differences: ~1e-8 relative, ~1e-5 at the corners of a
    strongly distorted radtan; tests/test_solve_speed_equiv.py), computed without the joint
    (points, 2, n) Jacobians: each camera's rays and their exact derivatives once
    (:func:`_ray_bank`), the variances from each camera's block of ``C`` plus the alignment's
    (:func:`_variance`)."""
    return _maps(cams, C, h, step_m, (noise_px,), pairs, align)[0]


def height_map_pair(cams: list[LocCamera], C: Array, h: float, step_m: float = 0.05,
                    noise_px: float = 0.0, align: bool = True) -> tuple[HeightMap, HeightMap]:
    """``(height_map(..., 0.0), height_map(..., noise_px, pairs=False))`` (the calibration's part
    with the pairs, and with the pixel noise added, singles only) from one set of rays and
    Jacobians."""
    cal, tot = _maps(cams, C, h, step_m, (0.0, noise_px), True, align)
    tot.pair = np.full(len(tot.grid), np.nan)
    return cal, tot


def _maps(cams: list[LocCamera], C: Array, h: float, step_m: float, noises: tuple[float, ...],
          pairs: bool, align: bool) -> list[HeightMap]:
    """One :class:`HeightMap` per pixel noise in ``noises``, sharing rays, Jacobians and
    calibration variances; the pairs (when asked) with the first noise."""
    grid = floor_grid(cams, h, step_m)
    off = offsets(cams)
    cols = [np.arange(off[i], off[i] + c.n) for i, c in enumerate(cams)]
    banks = [_ray_bank(c, grid) for c in cams]
    planes = [_plane_from(r, h) if r.ok.any() else (np.zeros((0, 2, c.n)), np.zeros((0, 2, 2)))
              for r, c in zip(banks, cams, strict=True)]
    al: _Align | None = None
    if align:
        allxy = np.concatenate([grid[r.ok, :2] for r in banks])
        centre = allxy.mean(0) if len(allxy) else np.zeros(2)
        n = off[-1] + cams[-1].n
        M = np.zeros((3, n))
        if len(allxy):
            B = _rigid2(allxy, centre).reshape(-1, 3)
            BtJ = np.zeros((3, n))
            row = 0
            for i, (J, _) in enumerate(planes):
                m = 2 * len(J)
                BtJ[:, cols[i]] = B[row:row + m].T @ J.reshape(m, len(cols[i]))   # m may be 0
                row += m
            M = np.linalg.lstsq(B.T @ B, BtJ, rcond=None)[0]
        CM = C @ M.T
        al = _Align(M, centre, CM, M @ CM)
    singles = [np.full((len(cams), len(grid)), np.nan) for _ in noises]
    for i, (r, (J, Ju)) in enumerate(zip(banks, planes, strict=True)):
        if r.ok.any():
            v = _variance(J, cols[i], C, grid[r.ok, :2], al)
            for single, noise in zip(singles, noises, strict=True):
                single[i, r.ok] = _sigma(v, Ju, noise)
    pair = np.full(len(grid), np.nan)
    if pairs:
        at: list[Array] = []
        got: list[Array] = []
        for i in range(len(cams)):
            for j in range(i + 1, len(cams)):
                ok = banks[i].ok & banks[j].ok
                if not ok.any():
                    continue
                Jp, Ju = _pair_from(banks[i], ok[banks[i].ok], banks[j], ok[banks[j].ok], uv=noises[0] > 0)
                at.append(np.flatnonzero(ok))
                got.append(_sigma(_variance(Jp, np.concatenate([cols[i], cols[j]]), C, grid[ok, :2], al),
                                  Ju, noises[0]))
        if at:   # each grid point's smallest over the pairs that see it (fmin: nan only where all are)
            np.fmin.at(pair, np.concatenate(at), np.concatenate(got))
    return [HeightMap(h, grid, single, pair if k == 0 else pair.copy())
            for k, single in enumerate(singles)]


def stats(values: Array) -> dict[str, float | int | None]:
    """n, p50, p95, max (mm, rounded) of the finite values."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if not len(v):
        return {"n": 0, "p50_mm": None, "p95_mm": None, "max_mm": None}
    return {"n": int(len(v)), "p50_mm": round(float(np.median(v)), 4),
            "p95_mm": round(float(np.percentile(v, 95)), 4), "max_mm": round(float(v.max()), 4)}


def gauge_basis(cams: list[LocCamera], removed: tuple[str, ...]) -> tuple[Array, Array]:
    """(G (n, d), w (n,)): how the joint layout moves under the ``removed`` rigid motions of the
    whole rig about the cameras' centroid, and the alignment metric."""
    p = np.array([c.T[:3, 3] for c in cams])
    q = p - p.mean(0)
    ell = max(float(np.sqrt(np.mean(np.sum(q ** 2, axis=1)))), 0.01) if len(p) > 1 else 1.0
    comps = ("tx", "ty", "tz", "rx", "ry", "rz")
    off = offsets(cams)
    n = off[-1] + cams[-1].n
    G = np.zeros((n, 6))
    w = np.zeros(n)
    for i, c in enumerate(cams):
        P = len(c.values)
        x, y, z = q[i]
        r = off[i] + P
        G[r:r + 3, :3] = np.eye(3)
        G[r:r + 3, 3:] = -np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
        G[r + 3:r + 6, 3:] = np.eye(3)
        w[r:r + 3] = 1.0
        w[r + 3:r + 6] = ell * ell
    return G[:, [comps.index(k) for k in removed]], w


def frame_covariance(cams: list[LocCamera], C: Array, removed: tuple[str, ...]) -> Array:
    """(d, d) covariance of the rig's best-fit rigid motion in the ``removed`` components: how
    well the frame itself (its x, y, yaw, ...) is pinned by what anchors it."""
    G, w = gauge_basis(cams, removed)
    GW = G.T * w
    A = np.linalg.lstsq(GW @ G, GW, rcond=None)[0]
    return A @ C @ A.T


def gauge_map(cams: list[LocCamera], removed: tuple[str, ...] = ("tx", "ty", "rz")) -> Array:
    """(n, n) ``I - P`` on the joint layout: what is left of a calibration error after the best
    alignment of the camera poses by the ``removed`` rigid motions (intrinsics untouched; metric and
    basis of solve/relative.py: positions in m, rotations weighed at the rig's size)."""
    G, w = gauge_basis(cams, removed)
    GW = G.T * w
    return np.eye(len(w)) - G @ np.linalg.lstsq(GW @ G, GW, rcond=None)[0]
