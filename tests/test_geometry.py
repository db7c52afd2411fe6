"""Tables and properties for pixart_cli.geometry, checked against OpenCV and scipy where they overlap."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from pixart_cli import geometry as g

# Double precision rotations composed of a handful of products: errors are a few ulp (~1e-15).
TIGHT = 1e-12

RNG = np.random.default_rng(1234)


def random_rotvecs(n: int) -> np.ndarray:
    """Uniform axes, angles uniform in [0, pi)."""
    axes = RNG.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return axes * RNG.uniform(0, math.pi, size=(n, 1))


def same_rotvec(a: np.ndarray, b: np.ndarray, tol: float = TIGHT) -> bool:
    """Equal rotation vectors, allowing the sign flip that is legal at an angle of exactly pi."""
    if np.allclose(a, b, atol=tol, rtol=0):
        return True
    return bool(abs(np.linalg.norm(a) - math.pi) < 1e-9 and np.allclose(a, -b, atol=tol, rtol=0))


ANGLES = [0.0, 1e-12, 1e-8, 1e-5, 1e-3, 0.5, 1.0, 2.0, 3.0, math.pi - 1e-3, math.pi - 1e-6,
          math.pi - 1e-9, math.pi]
AXES = [np.array(a, dtype=float) / np.linalg.norm(a)
        for a in ([1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -2, 3], [-0.3, 0.2, -0.9])]


@pytest.mark.parametrize("angle", ANGLES)
@pytest.mark.parametrize("axis", range(len(AXES)))
def test_rotvec_round_trip_table(angle: float, axis: int) -> None:
    r = AXES[axis] * angle
    R = g.rotvec_to_matrix(r)
    # independent implementation: OpenCV's Rodrigues
    R_cv, _ = cv2.Rodrigues(r.reshape(3, 1))
    assert np.allclose(R, R_cv, atol=TIGHT, rtol=0)
    assert np.allclose(R @ R.T, np.eye(3), atol=TIGHT)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=TIGHT)
    back = g.matrix_to_rotvec(R)
    # near pi the rotation vector is still recovered to ~1e-15 absolute (no sqrt(eps) loss)
    assert same_rotvec(back, r), (back, r)


def test_rotvec_small_angle_relative_precision() -> None:
    """At 1e-12 rad the round trip keeps full relative precision, not just absolute."""
    r = np.array([3e-13, -4e-13, 1.2e-12])
    back = g.matrix_to_rotvec(g.rotvec_to_matrix(r))
    assert np.allclose(back, r, rtol=1e-9, atol=0)


def test_rotvec_batched_matches_single_and_scipy() -> None:
    r = random_rotvecs(500)
    R = g.rotvec_to_matrix(r)
    assert R.shape == (500, 3, 3)
    assert np.allclose(R, Rotation.from_rotvec(r).as_matrix(), atol=TIGHT)
    assert np.allclose(R[7], g.rotvec_to_matrix(r[7]))
    back = g.matrix_to_rotvec(R)
    assert back.shape == (500, 3)
    assert np.allclose(back, r, atol=1e-10)


def test_ceiling_camera_near_pi() -> None:
    """A camera looking down (rotation of ~pi about x), the lab's case: matrix -> rotvec -> matrix."""
    for eps in (0.0, 1e-9, 1e-6, 1e-3):
        r = np.array([math.pi - eps, 0.0, 0.0])
        R = g.rotvec_to_matrix(r)
        back = g.matrix_to_rotvec(R)
        assert np.allclose(g.rotvec_to_matrix(back), R, atol=TIGHT)
        assert np.linalg.norm(back) == pytest.approx(math.pi - eps, abs=1e-12)


def test_quaternion_conventions() -> None:
    """q = [qx, qy, qz, qw]: a rotation of 90 deg about z is [0, 0, sin 45, cos 45]."""
    s = math.sqrt(0.5)
    R = g.quat_to_matrix([0, 0, s, s])
    assert np.allclose(R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=TIGHT)
    assert np.allclose(g.matrix_to_quat(R), [0, 0, s, s], atol=TIGHT)
    # the negated quaternion is the same rotation; matrix_to_quat returns qw >= 0
    assert np.allclose(g.quat_to_matrix([0, 0, -s, -s]), R, atol=TIGHT)
    # 180 deg about x: qw = 0
    assert np.allclose(g.quat_to_matrix([1, 0, 0, 0]), np.diag([1, -1, -1]), atol=TIGHT)
    # non-unit quaternions are normalised
    assert np.allclose(g.quat_to_matrix([0, 0, 2 * s, 2 * s]), R, atol=TIGHT)
    with pytest.raises(ValueError):
        g.quat_to_matrix([0, 0, 0, 0])


def test_quaternions_against_scipy() -> None:
    r = random_rotvecs(300)
    R = g.rotvec_to_matrix(r)
    q = g.matrix_to_quat(R)
    q_sp = Rotation.from_rotvec(r).as_quat()  # scipy is scalar-last too
    q_sp *= np.where(q_sp[:, 3:] < 0, -1, 1)
    assert np.allclose(q, q_sp, atol=TIGHT)
    assert np.all(q[:, 3] >= 0)
    assert np.allclose(g.quat_to_matrix(q), R, atol=TIGHT)


def test_skew_is_cross_product() -> None:
    a, b = RNG.normal(size=(2, 3))
    assert np.allclose(g.skew(a) @ b, np.cross(a, b))
    assert g.skew(RNG.normal(size=(4, 3))).shape == (4, 3, 3)


def test_compose_invert_transform_identities() -> None:
    rt_ab, rt_bc = np.concatenate([RNG.normal(size=(2, 3)), random_rotvecs(2)], axis=1)
    T_ab, T_bc = g.rt_to_T(rt_ab), g.rt_to_T(rt_bc)
    X_c = RNG.normal(size=(20, 3))
    T_ac = g.compose(T_ab, T_bc)
    assert np.allclose(g.transform(T_ac, X_c), g.transform(T_ab, g.transform(T_bc, X_c)))
    assert np.allclose(g.compose(T_ab, g.invert(T_ab)), np.eye(4), atol=TIGHT)
    assert np.allclose(g.invert(T_ab), np.linalg.inv(T_ab), atol=TIGHT)
    assert np.allclose(g.transform(g.invert(T_ab), g.transform(T_ab, X_c)), X_c, atol=TIGHT)
    assert np.allclose(g.compose_rt(rt_ab, rt_bc), g.T_to_rt(T_ac), atol=TIGHT)
    assert np.allclose(g.compose_rt(rt_ab, g.invert_rt(rt_ab)), np.zeros(6), atol=TIGHT)
    assert np.allclose(g.T_to_rt(g.rt_to_T(rt_ab)), rt_ab, atol=TIGHT)
    # single point and batched transforms
    assert g.transform(T_ab, X_c[0]).shape == (3,)
    Ts = g.rt_to_T(np.stack([rt_ab, rt_bc]))
    assert np.allclose(g.transform(Ts, X_c[:2]),
                       [g.transform(T_ab, X_c[0]), g.transform(T_bc, X_c[1])])
    # naming: T_a_b maps a point of frame b into frame a; the origin of b lands on t_a_b
    assert np.allclose(g.transform(T_ab, np.zeros(3)), rt_ab[:3])


def test_rotation_difference() -> None:
    Ra = g.rotvec_to_matrix([0.1, -0.2, 3.0])
    d = np.array([0.01, 0.02, -0.03])
    Rb = Ra @ g.rotvec_to_matrix(d)
    assert np.allclose(g.rotation_difference(Ra, Rb), d, atol=TIGHT)
    assert np.allclose(g.rotation_difference(Ra, Ra), 0, atol=TIGHT)
    # angle between two ceiling cameras flipped by ~pi about different axes
    Rc = g.rotvec_to_matrix([math.pi, 0, 0])
    Rd = g.rotvec_to_matrix([0, math.pi, 0])
    assert np.linalg.norm(g.rotation_difference(Rc, Rd)) == pytest.approx(math.pi, abs=1e-12)
    batch = g.rotation_difference(np.stack([Ra, Rc]), np.stack([Rb, Rc]))
    assert batch.shape == (2, 3)


@pytest.mark.parametrize("r", [np.zeros(3), np.array([1e-9, 0, 0]), np.array([0.3, -1.0, 0.5]),
                               np.array([0, 0, 3.0])])
def test_so3_jacobians_against_finite_differences(r: np.ndarray) -> None:
    """exp(r + d) = exp(J_l d) exp(r) to first order: compare J_l with a central difference of
    log(exp(r + h e_i) exp(r)^T). h = 1e-6 gives truncation ~h^2 and roundoff ~1e-16/h = 1e-10."""
    R0 = g.rotvec_to_matrix(r)
    h = 1e-6
    cols = []
    for e in np.eye(3):
        plus = g.matrix_to_rotvec(g.rotvec_to_matrix(r + h * e) @ R0.T)
        minus = g.matrix_to_rotvec(g.rotvec_to_matrix(r - h * e) @ R0.T)
        cols.append((plus - minus) / (2 * h))
    J_fd = np.stack(cols, axis=1)
    Jl = g.so3_left_jacobian(r)
    assert np.allclose(Jl, J_fd, atol=1e-8)
    assert np.allclose(Jl @ g.so3_left_jacobian_inv(r), np.eye(3), atol=1e-12)
    assert np.allclose(g.so3_right_jacobian(r), Jl.T, atol=1e-12)  # J_r = J_l^T for SO(3)
    batch = g.so3_left_jacobian(np.stack([r, r]))
    assert batch.shape == (2, 3, 3)


def test_orthonormalize() -> None:
    R = g.rotvec_to_matrix([math.pi, 0, 0])
    noisy = R + 1e-4 * RNG.normal(size=(3, 3))
    Q = g.orthonormalize(noisy)
    assert np.allclose(Q @ Q.T, np.eye(3), atol=TIGHT)
    assert np.linalg.det(Q) == pytest.approx(1.0)
    assert np.allclose(Q, R, atol=1e-3)
    assert g.orthonormalize(np.stack([noisy, noisy])).shape == (2, 3, 3)


# ---------------------------------------------------------------- visgeom transform values


def test_parse_planar() -> None:
    T = g.parse_transform([1.0, 2.0, math.pi / 2], z=2.6)
    assert np.allclose(T[:3, 3], [1, 2, 2.6])
    assert np.allclose(g.transform(T, [1, 0, 0]), [1, 3, 2.6])
    assert g.format_transform(T, 3) == pytest.approx([1.0, 2.0, math.pi / 2])
    with pytest.raises(ValueError, match="planar"):
        g.format_transform(g.parse_transform([0, 0, 0, 0.1, 0, 0]), 3)


def test_parse_formats_agree() -> None:
    """The same pose written in the 6, 7 and 12 formats parses to the same matrix."""
    rt = np.array([0.5, 0.5, 2.6, 3.1416, 0.0, 0.0])  # the sample rig's pose guess
    T6 = g.parse_transform(rt)
    q = Rotation.from_rotvec(rt[3:]).as_quat()
    T7 = g.parse_transform(list(rt[:3]) + list(q))
    T12 = g.parse_transform(np.hstack([T6[:3, :3], T6[:3, 3:]]).reshape(-1))
    assert np.allclose(T6, T7, atol=TIGHT)
    assert np.allclose(T6, T12, atol=TIGHT)
    # the rotation maps the camera's z (forward) to world -z: looking down
    assert np.allclose(T6[:3, 2], [0, 0, -1], atol=1e-4)


def test_parse_twelve_rounded_near_pi() -> None:
    """A 3x4 written with 4 decimals for a rotation of ~pi (where trace-based conversions lose
    accuracy) parses to a proper rotation close to the original."""
    R = g.rotvec_to_matrix([0.02, math.pi - 1e-7, 0.01])
    vals = np.round(np.hstack([R, [[0.5], [0.5], [2.6]]]).reshape(-1), 4)
    T = g.parse_transform(vals)
    Rp = T[:3, :3]
    assert np.allclose(Rp @ Rp.T, np.eye(3), atol=TIGHT)
    assert np.linalg.det(Rp) == pytest.approx(1.0)
    assert np.linalg.norm(g.rotation_difference(R, Rp)) < 2e-4


@pytest.mark.parametrize("bad, msg", [
    ([1, 2], "3, 6, 7 or 12"),
    ([0] * 5, "got 5"),
    ([0, 0, 0, float("nan"), 0, 0], "non-finite"),
    ([0, 0, float("inf")], "non-finite"),
    ([0, 0, 0, 0, 0, 0, 0], "zero"),
    ([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0], "not a rotation"),  # rank deficient
    ([-1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0], "not a rotation"),  # reflection
    ("abc", "numbers"),
])
def test_parse_rejects(bad: list[float], msg: str) -> None:
    with pytest.raises(ValueError, match=msg):
        g.parse_transform(bad)


@pytest.mark.parametrize("n", [6, 7, 12])
def test_format_parse_round_trip(n: int) -> None:
    for rv in list(random_rotvecs(20)) + [np.array([math.pi, 0, 0]), np.array([0, 0, 1e-12])]:
        T = g.rt_to_T(np.concatenate([RNG.normal(size=3), rv]))
        vals = g.format_transform(T, n)
        assert len(vals) == n
        assert all(isinstance(v, float) for v in vals)
        assert np.allclose(g.parse_transform(vals), T, atol=TIGHT)
    with pytest.raises(ValueError):
        g.format_transform(np.eye(4), 5)


finite = st.floats(-10, 10, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.tuples(finite, finite, finite), st.floats(0, math.pi), st.floats(-5, 5, allow_nan=False))
def test_property_rotvec_round_trip(axis: tuple[float, float, float], angle: float,
                                    tz: float) -> None:
    a = np.array(axis)
    if np.linalg.norm(a) < 1e-3:
        return
    r = a / np.linalg.norm(a) * angle
    R = g.rotvec_to_matrix(r)
    assert same_rotvec(g.matrix_to_rotvec(R), r, tol=1e-10)
    T = g.rt_to_T(np.concatenate([[0.0, 1.0, tz], r]))
    for n in (6, 7, 12):
        assert np.allclose(g.parse_transform(g.format_transform(T, n)), T, atol=1e-10)


def test_transform_rt_jacobian_against_finite_differences() -> None:
    """Central differences, h = 1e-7: truncation ~h^2, roundoff ~1e-16/h ~ 1e-9 (atol 1e-7)."""
    for rv in (np.array([0.3, -0.2, 1.0]), np.array([math.pi - 1e-3, 0.01, 0.0]), np.zeros(3)):
        rt = np.concatenate([[0.5, -0.4, 2.6], rv])
        X = RNG.normal(size=(10, 3))
        Xa, J, R = g.transform_rt_jacobian(rt, X)
        assert np.allclose(Xa, g.transform(g.rt_to_T(rt), X))
        assert np.allclose(g.transform_rt(rt, X), Xa)
        h = 1e-7
        J_fd = np.stack([(g.transform_rt(rt + h * e, X) - g.transform_rt(rt - h * e, X)) / (2 * h)
                         for e in np.eye(6)], axis=2)
        assert np.allclose(J, J_fd, atol=1e-7)
        assert np.allclose(R, g.rotvec_to_matrix(rv))


def _rx_ry_rz(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rx(roll) @ Ry(pitch) @ Rz(yaw), built from the elementary matrices (independent of g)."""
    c, s = math.cos, math.sin
    Rx = np.array([[1, 0, 0], [0, c(roll), -s(roll)], [0, s(roll), c(roll)]])
    Ry = np.array([[c(pitch), 0, s(pitch)], [0, 1, 0], [-s(pitch), 0, c(pitch)]])
    Rz = np.array([[c(yaw), -s(yaw), 0], [s(yaw), c(yaw), 0], [0, 0, 1]])
    out: np.ndarray = Rx @ Ry @ Rz
    return out


def test_matrix_to_rpy_round_trip_and_scipy() -> None:
    # Random rotations plus ceiling-camera poses (roll ~ pi, looking down). Away from gimbal lock
    # the angles come from atan2 of O(1) entries: a few ulp, so TIGHT holds for angles and rebuild.
    Rs = list(Rotation.from_rotvec(random_rotvecs(200)).as_matrix())
    Rs += [_rx_ry_rz(math.pi, 0.0, 0.3), _rx_ry_rz(-3.1, 0.02, -2.0), np.eye(3)]
    for R in Rs:
        roll, pitch, yaw = g.matrix_to_rpy(R)
        assert -math.pi / 2 <= pitch <= math.pi / 2
        assert np.allclose(_rx_ry_rz(roll, pitch, yaw), R, atol=TIGHT)
        ref = Rotation.from_matrix(R).as_euler("XYZ")  # scipy's intrinsic x-y-z: same convention
        # roll/yaw may be +-pi on either side of the cut: compare the wrapped difference
        d = (np.array([roll, pitch, yaw]) - ref + math.pi) % (2 * math.pi) - math.pi
        assert np.all(np.abs(d) < TIGHT), (R, (roll, pitch, yaw), ref)


@pytest.mark.parametrize("pitch", [math.pi / 2, -math.pi / 2])
def test_matrix_to_rpy_gimbal_lock(pitch: float) -> None:
    # Only roll +- yaw is defined there: the result must still rebuild the matrix, with yaw = 0.
    R = _rx_ry_rz(0.4, pitch, 1.1)
    roll, p, yaw = g.matrix_to_rpy(R)
    assert yaw == 0.0 and abs(p - pitch) < 1e-7
    assert np.allclose(_rx_ry_rz(roll, p, yaw), R, atol=1e-12)
