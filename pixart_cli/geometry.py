"""Rotations and rigid transforms (numpy), and visgeom's transform value formats.

Conventions (docs/conventions.md):

- ``T_a_b`` is a 4x4 homogeneous matrix that maps points from frame b into frame a:
  ``X_a = R_a_b @ X_b + t_a_b``. So ``compose(T_a_b, T_b_c) -> T_a_c`` reads right.
- ``rt`` is a 6-vector ``[tx, ty, tz, rx, ry, rz]``: translation (metres) then rotation vector
  (axis times angle, radians). This is visgeom's 6-value format.
- Quaternions are ``[qx, qy, qz, qw]`` (scalar last, as scipy and visgeom's 7-value format).
  Functions returning quaternions pick the sign with ``qw >= 0``.
- Rotation vectors returned have angle in ``[0, pi]``; at exactly pi the sign of the axis is arbitrary.

Functions accept a single item (``(3,)``, ``(3, 3)``, ``(4, 4)``) or a batch with a leading axis
(``(N, 3)``, ``(N, 3, 3)``, ``(N, 4, 4)``) where stated, and return the same kind.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

__all__ = [
    "skew", "rotvec_to_matrix", "matrix_to_rotvec", "quat_to_matrix", "matrix_to_quat",
    "rt_to_T", "T_to_rt", "compose", "invert", "transform", "compose_rt", "invert_rt",
    "transform_rt", "transform_rt_jacobian",
    "rotation_difference", "so3_left_jacobian", "so3_left_jacobian_inv", "so3_right_jacobian",
    "orthonormalize", "parse_transform", "format_transform", "rot_z", "matrix_to_rpy",
]

# Below this angle (rad) the Rodrigues coefficients use their Taylor series (truncation < 1e-20).
_SMALL = 1e-4


def skew(v: ArrayLike) -> Array:
    """Cross-product matrix: ``skew(v) @ w == cross(v, w)``. (3,) -> (3, 3) or (N, 3) -> (N, 3, 3)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def _angle(r: Array) -> Array:
    return np.sqrt(np.einsum("...i,...i->...", r, r))


def rotvec_to_matrix(r: ArrayLike) -> Array:
    """Rotation vector (rad) to rotation matrix (Rodrigues). (3,) -> (3, 3), (N, 3) -> (N, 3, 3)."""
    r = np.asarray(r, dtype=float)
    if r.shape[-1:] != (3,):
        raise ValueError(f"rotation vector must have 3 components, got shape {r.shape}")
    th = _angle(r)
    small = th < _SMALL
    ths = np.where(small, 1.0, th)
    th2 = th * th
    a = np.where(small, 1.0 - th2 / 6.0 + th2 * th2 / 120.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th2 / 24.0 + th2 * th2 / 720.0, (1.0 - np.cos(ths)) / (ths * ths))
    K = skew(r)
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def matrix_to_quat(R: ArrayLike) -> Array:
    """Rotation matrix to unit quaternion ``[qx, qy, qz, qw]`` with ``qw >= 0``.

    Shepperd's method (uses the largest of the four squared components), accurate at every angle
    including pi. (3, 3) -> (4,), (N, 3, 3) -> (N, 4). R should be orthonormal (see orthonormalize).
    """
    R = np.asarray(R, dtype=float)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrix must be 3x3, got shape {R.shape}")
    single = R.ndim == 2
    Rb = R.reshape(-1, 3, 3)
    m00, m11, m22 = Rb[:, 0, 0], Rb[:, 1, 1], Rb[:, 2, 2]
    tr = m00 + m11 + m22
    # 4*q_i^2 candidates: w, x, y, z
    cand = np.stack([1 + tr, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], axis=1)
    k = np.argmax(cand, axis=1)
    s = 2.0 * np.sqrt(np.maximum(cand[np.arange(len(k)), k], 1e-300))  # = 4*|q_k|
    d21 = Rb[:, 2, 1] - Rb[:, 1, 2]
    d02 = Rb[:, 0, 2] - Rb[:, 2, 0]
    d10 = Rb[:, 1, 0] - Rb[:, 0, 1]
    s01 = Rb[:, 0, 1] + Rb[:, 1, 0]
    s02 = Rb[:, 0, 2] + Rb[:, 2, 0]
    s12 = Rb[:, 1, 2] + Rb[:, 2, 1]
    # rows of (x, y, z, w) * s for each pivot choice
    opts = np.stack([
        np.stack([d21, d02, d10, s * s / 4], axis=1),
        np.stack([s * s / 4, s01, s02, d21], axis=1),
        np.stack([s01, s * s / 4, s12, d02], axis=1),
        np.stack([s02, s12, s * s / 4, d10], axis=1),
    ], axis=0)
    q = opts[k, np.arange(len(k))] / s[:, None]
    q *= np.where(q[:, 3] < 0, -1.0, 1.0)[:, None]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q[0] if single else q


def quat_to_matrix(q: ArrayLike) -> Array:
    """Quaternion ``[qx, qy, qz, qw]`` (normalised here; must be non-zero) to rotation matrix.
    (4,) -> (3, 3), (N, 4) -> (N, 3, 3)."""
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (4,):
        raise ValueError(f"quaternion must have 4 components, got shape {q.shape}")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(~(n > 0)) or not np.all(np.isfinite(n)):
        raise ValueError("quaternion must be finite and non-zero")
    x, y, z, w = np.moveaxis(q / n, -1, 0)
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def _quat_to_rotvec(q: Array) -> Array:
    """(N, 4) unit quaternions with qw >= 0 -> (N, 3) rotation vectors, angle in [0, pi]."""
    v = q[:, :3]
    w = q[:, 3]
    n = np.linalg.norm(v, axis=1)
    small = n < 1e-8
    ns = np.where(small, 1.0, n)
    ws = np.where(small, np.maximum(w, 1e-300), w)
    # 2*atan2(n, w)/n, series 2/w*(1 - n^2/(3 w^2)) near the identity (w ~ 1 there)
    f = np.where(small, 2.0 / ws * (1.0 - n * n / (3.0 * ws * ws)), 2.0 * np.arctan2(n, w) / ns)
    out: Array = v * f[:, None]
    return out


def matrix_to_rotvec(R: ArrayLike) -> Array:
    """Rotation matrix to rotation vector (rad), angle in [0, pi]; stable near 0 and near pi.
    (3, 3) -> (3,), (N, 3, 3) -> (N, 3)."""
    R = np.asarray(R, dtype=float)
    single = R.ndim == 2
    q = matrix_to_quat(R.reshape(-1, 3, 3))
    r = _quat_to_rotvec(q)
    return r[0] if single else r


def matrix_to_rpy(R: ArrayLike) -> tuple[float, float, float]:
    """(roll, pitch, yaw) rad with ``R = Rx(roll) @ Ry(pitch) @ Rz(yaw)`` (intrinsic x-y-z), (3, 3).

    roll, yaw in (-pi, pi], pitch in [-pi/2, pi/2]. From the entries of that product:
    ``R[0, 2] = sin(pitch)``, ``R[1, 2] = -sin(roll) cos(pitch)``, ``R[2, 2] = cos(roll) cos(pitch)``,
    ``R[0, 1] = -cos(pitch) sin(yaw)``, ``R[0, 0] = cos(pitch) cos(yaw)``. At gimbal lock
    (|cos(pitch)| < 1e-9) only roll + yaw (or roll - yaw) is defined: yaw is set to 0 and roll
    taken from ``R = Rx(roll) Ry(pitch)`` (``R[2, 1] = sin(roll)``, ``R[1, 1] = cos(roll)``).
    R should be orthonormal (see orthonormalize).
    """
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"rotation matrix must be 3x3, got shape {R.shape}")
    cp = math.hypot(R[0, 0], R[0, 1])  # |cos(pitch)|, better conditioned than asin near +-pi/2
    pitch = math.atan2(R[0, 2], cp)
    if cp < 1e-9:
        return math.atan2(R[2, 1], R[1, 1]), pitch, 0.0
    return math.atan2(-R[1, 2], R[2, 2]), pitch, math.atan2(-R[0, 1], R[0, 0])


def rot_z(theta: float) -> Array:
    """Rotation by ``theta`` rad about z, (3, 3)."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rt_to_T(rt: ArrayLike) -> Array:
    """``[tx, ty, tz, rx, ry, rz]`` to a 4x4 transform. (6,) -> (4, 4), (N, 6) -> (N, 4, 4)."""
    rt = np.asarray(rt, dtype=float)
    if rt.shape[-1:] != (6,):
        raise ValueError(f"rt must have 6 components, got shape {rt.shape}")
    T = np.zeros(rt.shape[:-1] + (4, 4))
    T[..., :3, :3] = rotvec_to_matrix(rt[..., 3:])
    T[..., :3, 3] = rt[..., :3]
    T[..., 3, 3] = 1.0
    return T


def T_to_rt(T: ArrayLike) -> Array:
    """4x4 transform to ``[tx, ty, tz, rx, ry, rz]``. (4, 4) -> (6,), (N, 4, 4) -> (N, 6)."""
    T = np.asarray(T, dtype=float)
    if T.shape[-2:] not in ((4, 4), (3, 4)):
        raise ValueError(f"transform must be 4x4 or 3x4, got shape {T.shape}")
    return np.concatenate([T[..., :3, 3], matrix_to_rotvec(T[..., :3, :3])], axis=-1)


def compose(T_a_b: ArrayLike, T_b_c: ArrayLike) -> Array:
    """``T_a_c = T_a_b @ T_b_c`` (4x4, or batched (N, 4, 4) broadcasting)."""
    return np.asarray(T_a_b, dtype=float) @ np.asarray(T_b_c, dtype=float)


def invert(T: ArrayLike) -> Array:
    """Inverse of a rigid transform (uses R^T, exact for rotations). (4, 4) or (N, 4, 4)."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    out = np.zeros(T.shape[:-2] + (4, 4))
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def transform(T_a_b: ArrayLike, X_b: ArrayLike) -> Array:
    """Points in frame b to frame a: ``X_a = R X_b + t``. X (3,) or (N, 3); T (4, 4) or (N, 4, 4)."""
    T = np.asarray(T_a_b, dtype=float)
    X = np.asarray(X_b, dtype=float)
    if X.shape[-1:] != (3,):
        raise ValueError(f"points must have 3 coordinates, got shape {X.shape}")
    out: Array = np.einsum("...ij,...j->...i", T[..., :3, :3], X) + T[..., :3, 3]
    return out


def transform_rt(rt_a_b: ArrayLike, X_b: ArrayLike) -> Array:
    """Points (N, 3) or (3,) in frame b to frame a, the pose given as ``rt_a_b`` (6,)."""
    rt = np.asarray(rt_a_b, dtype=float)
    R = rotvec_to_matrix(rt[3:])
    out: Array = np.asarray(X_b, dtype=float) @ R.T + rt[:3]
    return out


def transform_rt_jacobian(rt_a_b: ArrayLike, X_b: ArrayLike) -> tuple[Array, Array, Array]:
    """``X_a = R(r) X_b + t`` and its Jacobians, for the solver.

    rt_a_b (6,) = [t, r]; X_b (N, 3). Returns X_a (N, 3), dX_a/d(rt) (N, 3, 6) (columns t then r:
    ``dX_a/dr = -skew(R X_b) J_l(r)``, exact for the rotation vector parametrisation) and
    dX_a/dX_b = R (3, 3), the same for every point.
    """
    rt = np.asarray(rt_a_b, dtype=float)
    X = np.asarray(X_b, dtype=float).reshape(-1, 3)
    R = rotvec_to_matrix(rt[3:])
    RX = X @ R.T
    J = np.empty((len(X), 3, 6))
    J[:, :, :3] = np.eye(3)
    J[:, :, 3:] = -skew(RX) @ so3_left_jacobian(rt[3:])
    return RX + rt[:3], J, R


def compose_rt(rt_a_b: ArrayLike, rt_b_c: ArrayLike) -> Array:
    """``rt_a_c`` from ``rt_a_b`` and ``rt_b_c`` (6,) or (N, 6)."""
    return T_to_rt(compose(rt_to_T(rt_a_b), rt_to_T(rt_b_c)))


def invert_rt(rt: ArrayLike) -> Array:
    """``rt_b_a`` from ``rt_a_b``, (6,) or (N, 6)."""
    return T_to_rt(invert(rt_to_T(rt)))


def rotation_difference(R_a: ArrayLike, R_b: ArrayLike) -> Array:
    """``log(R_a^T R_b)`` as a rotation vector (rad): the rotation taking R_a to R_b, expressed in
    R_a's frame. Its norm is the angle between the two rotations. (3, 3) -> (3,), batched (N, 3)."""
    Ra = np.asarray(R_a, dtype=float)
    Rb = np.asarray(R_b, dtype=float)
    return matrix_to_rotvec(np.swapaxes(Ra, -1, -2) @ Rb)


def _jac_coeffs(r: Array) -> tuple[Array, Array, Array]:
    th = _angle(r)
    small = th < _SMALL
    ths = np.where(small, 1.0, th)
    th2 = th * th
    a = np.where(small, 0.5 - th2 / 24.0 + th2 * th2 / 720.0, (1.0 - np.cos(ths)) / (ths * ths))
    b = np.where(small, 1.0 / 6.0 - th2 / 120.0 + th2 * th2 / 5040.0,
                 (ths - np.sin(ths)) / (ths * ths * ths))
    return th, a, b


def so3_left_jacobian(r: ArrayLike) -> Array:
    """Left Jacobian of SO(3), J_l(r) = I + (1-cos t)/t^2 K + (t - sin t)/t^3 K^2 (K = skew(r)):
    ``exp(r + d) ~= exp(J_l(r) d) exp(r)`` for small d. (3,) -> (3, 3), (N, 3) -> (N, 3, 3)."""
    r = np.asarray(r, dtype=float)
    _, a, b = _jac_coeffs(r)
    K = skew(r)
    return np.broadcast_to(np.eye(3), K.shape) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def so3_right_jacobian(r: ArrayLike) -> Array:
    """Right Jacobian of SO(3), J_r(r) = J_l(-r): ``exp(r + d) ~= exp(r) exp(J_r(r) d)``."""
    return so3_left_jacobian(-np.asarray(r, dtype=float))


def so3_left_jacobian_inv(r: ArrayLike) -> Array:
    """Inverse of :func:`so3_left_jacobian`: I - K/2 + (1/t^2 - (1+cos t)/(2 t sin t)) K^2.
    Singular at angle 2*pi (never reached by rotation vectors of angle <= pi)."""
    r = np.asarray(r, dtype=float)
    th = _angle(r)
    small = th < _SMALL
    ths = np.where(small, 1.0, th)
    th2 = th * th
    c = np.where(small, 1.0 / 12.0 + th2 / 720.0 + th2 * th2 / 30240.0,
                 1.0 / (ths * ths) - (1.0 + np.cos(ths)) / (2.0 * ths * np.sin(ths)))
    K = skew(r)
    return np.broadcast_to(np.eye(3), K.shape) - 0.5 * K + c[..., None, None] * (K @ K)


def orthonormalize(R: ArrayLike) -> Array:
    """Nearest rotation matrix (Frobenius norm) by SVD: ``U diag(1, 1, det(U V^T)) V^T``.
    (3, 3) or (N, 3, 3). Works at any angle including pi."""
    R = np.asarray(R, dtype=float)
    U, _, Vt = np.linalg.svd(R)
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0, 1.0, d)
    D = np.zeros(R.shape[:-2] + (3,))
    D[..., 0] = 1.0
    D[..., 1] = 1.0
    D[..., 2] = d
    out: Array = (U * D[..., None, :]) @ Vt
    return out


# Singular values of a 12-value rotation block must lie within this band (rounded values are fine).
_ORTHO_TOL = 0.05


def parse_transform(values: Sequence[float] | ArrayLike, z: float = 0.0) -> Array:
    """A visgeom transform value to a 4x4 matrix ``T`` with ``X_out = R X_in + t``.

    Formats by length: 3 ``[x, y, theta]`` (planar, rotation theta rad about z, at height ``z``);
    6 ``[tx, ty, tz, rx, ry, rz]`` (rotation vector); 7 ``[tx, ty, tz, qx, qy, qz, qw]`` (quaternion,
    normalised); 12 row-major 3x4 ``[R | t]`` (R re-orthonormalised by SVD). Raises ValueError for
    other lengths, non-finite numbers, a zero quaternion, or a 3x3 block that is not nearly a rotation.
    """
    try:
        v = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError("transform value must be a list of numbers") from None
    if v.size not in (3, 6, 7, 12):
        raise ValueError(f"transform value must have 3, 6, 7 or 12 numbers, got {v.size}")
    if not np.all(np.isfinite(v)):
        raise ValueError("transform value contains a non-finite number")
    T = np.eye(4)
    if v.size == 3:
        T[:3, :3] = rot_z(float(v[2]))
        T[:3, 3] = [v[0], v[1], z]
    elif v.size == 6:
        T = rt_to_T(v)
    elif v.size == 7:
        if not np.linalg.norm(v[3:]) > 1e-12:
            raise ValueError("transform quaternion [qx, qy, qz, qw] is zero")
        T[:3, :3] = quat_to_matrix(v[3:])
        T[:3, 3] = v[:3]
    else:
        M = v.reshape(3, 4)
        sv = np.linalg.svd(M[:, :3], compute_uv=False)
        if sv[-1] < 1 - _ORTHO_TOL or sv[0] > 1 + _ORTHO_TOL or np.linalg.det(M[:, :3]) <= 0:
            raise ValueError(
                "transform 3x4 [R|t]: R is not a rotation matrix "
                f"(singular values {sv[0]:.3g}..{sv[-1]:.3g}, det {np.linalg.det(M[:, :3]):.3g})")
        T[:3, :3] = orthonormalize(M[:, :3])
        T[:3, 3] = M[:, 3]
    return T


def format_transform(T: ArrayLike, n: int = 6) -> list[float]:
    """A 4x4 transform as a visgeom value of ``n`` numbers (3, 6, 7 or 12), the inverse of
    :func:`parse_transform`. For n=3 the height (tz) is dropped and the rotation must be about z
    (within 1e-6 rad), else ValueError. Quaternions have qw >= 0."""
    T = np.asarray(T, dtype=float)
    if T.shape not in ((4, 4), (3, 4)):
        raise ValueError(f"transform must be 4x4, got shape {T.shape}")
    R = T[:3, :3]
    t = T[:3, 3]
    if n == 3:
        r = matrix_to_rotvec(R)
        if math.hypot(r[0], r[1]) > 1e-6:
            raise ValueError("transform is not planar (rotation not about z): cannot write 3 values")
        theta = math.atan2(R[1, 0], R[0, 0])
        return [float(t[0]), float(t[1]), theta]
    if n == 6:
        return [float(x) for x in T_to_rt(T)]
    if n == 7:
        return [float(x) for x in np.concatenate([t, matrix_to_quat(R)])]
    if n == 12:
        return [float(x) for x in np.hstack([R, t[:, None]]).reshape(-1)]
    raise ValueError(f"transform format must have 3, 6, 7 or 12 numbers, got {n}")


# Rigid alignment of two sets of camera poses (nightly drift, cross-validation, relative sigmas).
RIGID6 = ("tx", "ty", "tz", "rx", "ry", "rz")   # all six rigid motions removed
FLOOR4 = ("tx", "ty", "tz", "rz")               # a floor-anchored frame: translations and yaw only


def rigid_fit(pa: np.ndarray, Ra: np.ndarray, pb: np.ndarray, Rb: np.ndarray, ell: float,
              removed: tuple[str, ...] = RIGID6, *, wp: np.ndarray | None = None,
              wr: np.ndarray | None = None) -> np.ndarray:
    """The rigid motion G (4, 4) minimising ``sum |pb - (R pa + t)|^2 + l^2/2 |Rb - R Ra|_F^2`` (the
    metric of :func:`residual_map`: for small angles ``|Rb - R Ra|_F^2 = 2 |dtheta|^2``), over all
    rotations (``RIGID6``) or rotations about z only (``FLOOR4``). ``pa``, ``pb`` (N, 3), ``Ra``,
    ``Rb`` (N, 3, 3). Apply as ``G @ T_a`` to bring calibration a onto b.

    Optional per-camera weights (N,): ``wp`` on the position terms and ``wr`` on the orientation
    terms, i.e. ``sum wp_n |pb_n - (R pa_n + t)|^2 + l^2/2 sum wr_n |Rb_n - R Ra_n|_F^2`` (the
    centroids become ``wp``-weighted means); None is all ones (exactly the unweighted fit)."""
    pa, pb = np.asarray(pa, dtype=float), np.asarray(pb, dtype=float)
    if wp is None:
        ca, cb = pa.mean(0), pb.mean(0)
        M = (pb - cb).T @ (pa - ca)
    else:
        wp = np.asarray(wp, dtype=float)
        w = wp / wp.sum()
        ca, cb = w @ pa, w @ pb
        M = ((pb - cb) * wp[:, None]).T @ (pa - ca)
    if wr is None:
        M = M + 0.5 * ell * ell * np.einsum("nij,nkj->ik", Rb, Ra)
    else:
        M = M + 0.5 * ell * ell * np.einsum("n,nij,nkj->ik", np.asarray(wr, dtype=float), Rb, Ra)
    if tuple(removed) == RIGID6:
        U, _, Vt = np.linalg.svd(M)
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
        Rg = U @ D @ Vt
    elif tuple(removed) == FLOOR4:
        th = np.arctan2(M[1, 0] - M[0, 1], M[0, 0] + M[1, 1])
        c, s = np.cos(th), np.sin(th)
        Rg = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    else:
        raise ValueError(f"rigid_fit: unsupported set of removed motions {removed}")
    G = np.eye(4)
    G[:3, :3] = Rg
    G[:3, 3] = cb - Rg @ ca
    return G
