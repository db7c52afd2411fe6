"""Contract tests run once per registered camera model, plus model-specific domain checks and
cross-checks against OpenCV (cv2.projectPoints for radtan, cv2.fisheye.projectPoints for kb)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pixart_cli import cameras
from pixart_cli.cameras.base import CameraModel

W, H = 1024, 768
F = 1200.0

# Typical IR-camera parameters (fu ~1200, slight distortion) per model; a model registered later
# without an entry here is tested with its from_pinhole start value.
TYPICAL: dict[str, list[float]] = {
    "pinhole": [1200, 1210, 512, 384],
    "eucm": [0.55, 1.1, 1200, 1210, 520, 380],
    "ucm": [0.3, 1200, 1210, 520, 380],
    "mei": [0.3, -0.1, 0.02, 0.001, 0.001, -0.0015, 1200, 1210, 520, 380],
    "radtan": [1200, 1210, 520, 380, -0.12, 0.05, 0.001, -0.002, 0.01],
    "kb": [1200, 1210, 520, 380, 0.05, -0.01, 0.003, -0.001],
    "ds": [1200, 1210, 520, 380, -0.1, 0.55],
}
# Wide-angle settings exercising the other branches of the domains (alpha > 0.5, xi > 1, points
# behind the camera, strong distortion).
WIDE: dict[str, list[float]] = {
    "pinhole": [400, 410, 512, 384],
    "eucm": [0.7, 1.2, 400, 410, 512, 384],
    "ucm": [1.5, 400, 410, 512, 384],
    "mei": [1.2, -0.05, 0.01, 0.0005, 0.002, -0.001, 400, 410, 512, 384],
    "radtan": [400, 410, 512, 384, -0.3, 0.08, 0.002, -0.001, -0.01],
    "kb": [400, 410, 512, 384, 0.1, -0.01, 0.002, 0.0],
    "ds": [400, 410, 512, 384, -0.2, 0.6],
}
NAMES = sorted(cameras.MODELS)


def typical(name: str) -> np.ndarray:
    model = cameras.get(name)
    if name in TYPICAL:
        return np.array(TYPICAL[name], dtype=float)
    return model.from_pinhole(F, F, W / 2, H / 2)


def image_grid(nu: int = 33, nv: int = 25) -> np.ndarray:
    """Pixels (N, 2) covering the whole 1024x768 image, corners included (pixel centres 0..1023)."""
    u, v = np.meshgrid(np.linspace(0, W - 1, nu), np.linspace(0, H - 1, nv))
    return np.stack([u.ravel(), v.ravel()], axis=1)


def sphere(n: int, seed: int = 0) -> np.ndarray:
    """n random directions uniform over the whole sphere, with random norms in [0.5, 5]."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.5, 5, size=(n, 1))


def unit(X: np.ndarray) -> np.ndarray:
    return X / np.linalg.norm(X, axis=1, keepdims=True)


@pytest.fixture(params=NAMES)
def name(request: pytest.FixtureRequest) -> str:
    return str(request.param)


# ---------------------------------------------------------------- registry and parameters


def test_registry_matches_implementation(name: str) -> None:
    model = cameras.get(name)
    assert isinstance(model, CameraModel)
    assert model.name == name
    assert model.params == cameras.MODELS[name].params
    lo, hi = model.bounds()
    assert lo.shape == hi.shape == (model.n_params,)
    assert np.all(lo < hi)
    # the start value from a pinhole and the typical values are inside the bounds
    model.check(model.from_pinhole(F, F, W / 2, H / 2))
    model.check(typical(name))


def test_check_rejects_invalid_parameters(name: str) -> None:
    model = cameras.get(name)
    v = typical(name)
    with pytest.raises(ValueError, match=f"expected {model.n_params} numbers"):
        model.check(v[:-1])
    with pytest.raises(ValueError, match=f"expected {model.n_params} numbers"):
        model.check(np.append(v, 1.0))
    lo, hi = model.bounds()
    for i, pname in enumerate(model.params):
        for bad in (math.nan, math.inf, -math.inf):
            w = v.copy()
            w[i] = bad
            with pytest.raises(ValueError, match=pname):
                model.check(w)
        for bad in (lo[i] - 1.0 - abs(lo[i]), hi[i] + 1.0 + abs(hi[i])):
            if np.isfinite(bad):
                w = v.copy()
                w[i] = bad
                with pytest.raises(ValueError, match=f"{pname} = .* outside"):
                    model.check(w)
    with pytest.raises(ValueError):
        model.project(v[:-1], np.array([[0.0, 0.0, 1.0]]))


# ---------------------------------------------------------------- round trips


def test_unproject_project_covers_image(name: str) -> None:
    """Every pixel of the image has a ray, and projecting it back returns the pixel.
    Closed-form models are exact to ~1e-12 px; iterative ones stop at a residual of 1e-13 in
    normalised units (~1e-10 px at f = 1200), so 1e-7 px leaves a wide margin yet catches any
    formula error (which would show up at >= 1e-3 px)."""
    model = cameras.get(name)
    v = typical(name)
    q = image_grid()
    rays, ok = model.unproject(v, q)
    assert ok.all()
    assert np.allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-12)
    for depth in (0.3, 2.7):
        uv, ok2 = model.project(v, rays * depth)
        assert ok2.all()
        assert np.abs(uv - q).max() < 1e-7


def test_project_unproject_over_sphere(name: str) -> None:
    """Where project says a point is valid (and lands within 5000 px of the image, beyond which
    iterative unprojection may legitimately give up), unproject returns its direction."""
    model = cameras.get(name)
    v = typical(name)
    X = sphere(4000)
    uv, ok = model.project(v, X)
    assert np.isfinite(uv).all()
    near = ok & (np.abs(uv - [W / 2, H / 2]).max(axis=1) < 5000)
    assert near.sum() > 500
    rays, ok2 = model.unproject(v, uv[near])
    assert ok2.all()
    assert np.abs(rays - unit(X[near])).max() < 1e-9


def test_single_and_empty_inputs(name: str) -> None:
    model = cameras.get(name)
    v = typical(name)
    uv, ok = model.project(v, [0.1, -0.2, 2.0])
    assert uv.shape == (1, 2) and ok.shape == (1,) and ok[0]
    uv, ok, JX, Jp = model.project_jacobian(v, np.zeros((0, 3)))
    assert uv.shape == (0, 2) and JX.shape == (0, 2, 3) and Jp.shape == (0, 2, model.n_params)
    rays, ok = model.unproject(v, np.zeros((0, 2)))
    assert rays.shape == (0, 3)


def test_degenerate_points_flagged_and_finite(name: str) -> None:
    """The camera centre and the point straight behind it cannot be projected by any model at
    these parameters; outputs stay finite (undefined but usable in masked arithmetic)."""
    model = cameras.get(name)
    v = typical(name)
    X = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, 1.0]])
    uv, ok, JX, Jp = model.project_jacobian(v, X)
    assert list(ok) == [False, False, True]
    assert np.isfinite(uv).all() and np.isfinite(JX).all() and np.isfinite(Jp).all()
    assert np.allclose(uv[2], model.pinhole(v)[2:], atol=1e-9)  # the axis hits the principal point
    X = sphere(2000, seed=3)
    uv, ok, JX, Jp = model.project_jacobian(v, X)
    assert np.isfinite(uv).all() and np.isfinite(JX).all() and np.isfinite(Jp).all()
    assert (JX[~ok] == 0).all() and (Jp[~ok] == 0).all()


# ---------------------------------------------------------------- Jacobians


def jacobian_points(name: str) -> np.ndarray:
    """Points over the image and somewhat beyond it (up to 1.5x the half-diagonal), 0.3-6 m away."""
    model = cameras.get(name)
    v = typical(name)
    rng = np.random.default_rng(7)
    q = np.column_stack([rng.uniform(-0.25 * W, 1.25 * W, 300), rng.uniform(-0.25 * H, 1.25 * H, 300)])
    rays, ok = model.unproject(v, q)
    rays = rays[ok]
    assert len(rays) > 250
    X: np.ndarray = rays * rng.uniform(0.3, 6, size=(len(rays), 1))
    return X


def test_point_jacobian_matches_finite_differences(name: str) -> None:
    """Central differences with h = 1e-6 m: truncation ~h^2 * |d3u/dX3| (< 1e-7 px/m here) and
    roundoff ~1e-16 * 1e3 px / 1e-6 m = 1e-7 px/m, against entries up to ~4000 px/m; so
    |J - J_fd| < 1e-5 * (|J_fd| + 1) px/m."""
    model = cameras.get(name)
    v = typical(name)
    X = jacobian_points(name)
    uv, ok, JX, _ = model.project_jacobian(v, X)
    assert ok.all()
    uv_p, _ = model.project(v, X)
    assert np.array_equal(uv, uv_p)
    h = 1e-6
    J_fd = np.stack([(model.project(v, X + h * e)[0] - model.project(v, X - h * e)[0]) / (2 * h)
                     for e in np.eye(3)], axis=2)
    assert np.all(np.abs(JX - J_fd) < 1e-5 * (np.abs(J_fd) + 1))


def test_parameter_jacobian_matches_finite_differences(name: str) -> None:
    """Central differences with h_i = 1e-6 max(|p_i|, 1): roundoff ~1e-16 * 1e3 px / h_i and
    truncation ~h_i^2 * |d3u/dp3| stay below 1e-5 of each column's scale (|column| + 1)."""
    model = cameras.get(name)
    v = typical(name)
    X = jacobian_points(name)
    _, ok, _, Jp = model.project_jacobian(v, X)
    assert Jp.shape == (len(X), 2, model.n_params)
    cols = []
    for i in range(model.n_params):
        h = 1e-6 * max(abs(v[i]), 1.0)
        e = np.zeros_like(v)
        e[i] = h
        cols.append((model.project(v + e, X)[0] - model.project(v - e, X)[0]) / (2 * h))
    J_fd = np.stack(cols, axis=2)
    assert np.all(np.abs(Jp - J_fd) < 1e-5 * (np.abs(J_fd) + 1))


def test_jacobians_wide_angle_over_sphere(name: str) -> None:
    """Both Jacobians at wide-angle settings, over every valid direction of the sphere whose
    central-difference stencil stays inside the domain and lands within 3000 px of the centre.
    Same step sizes and tolerance as above."""
    model = cameras.get(name)
    v = np.array(WIDE.get(name, typical(name)), dtype=float)
    X = sphere(3000, seed=11)
    h = 1e-6
    uv, ok = model.project(v, X)
    for e in np.eye(3):
        ok &= model.project(v, X + h * e)[1] & model.project(v, X - h * e)[1]
    ok &= np.abs(uv - [W / 2, H / 2]).max(axis=1) < 3000
    X = X[ok]
    assert len(X) > 600  # pinhole and radtan see less than half the sphere
    _, ok2, JX, Jp = model.project_jacobian(v, X)
    assert ok2.all()
    J_fd = np.stack([(model.project(v, X + h * e)[0] - model.project(v, X - h * e)[0]) / (2 * h)
                     for e in np.eye(3)], axis=2)
    assert np.all(np.abs(JX - J_fd) < 1e-5 * (np.abs(J_fd) + 1))
    cols = []
    for i in range(model.n_params):
        hp = 1e-6 * max(abs(v[i]), 1.0)
        e = np.zeros_like(v)
        e[i] = hp
        cols.append((model.project(v + e, X)[0] - model.project(v - e, X)[0]) / (2 * hp))
    Jp_fd = np.stack(cols, axis=2)
    assert np.all(np.abs(Jp - Jp_fd) < 1e-5 * (np.abs(Jp_fd) + 1))


def test_wide_angle_round_trip_over_sphere(name: str) -> None:
    """As test_project_unproject_over_sphere at the wide-angle settings (incl. points behind)."""
    model = cameras.get(name)
    v = np.array(WIDE.get(name, typical(name)), dtype=float)
    X = sphere(4000, seed=12)
    uv, ok = model.project(v, X)
    near = ok & (np.abs(uv - [W / 2, H / 2]).max(axis=1) < 5000)
    rays, ok2 = model.unproject(v, uv[near])
    assert ok2.all()
    assert np.abs(rays - unit(X[near])).max() < 1e-9


# ---------------------------------------------------------------- start values


def test_from_pinhole_agrees_near_centre(name: str) -> None:
    """Within 5 deg of the axis the start value projects like the pinhole to 1e-6 px (the
    models here reduce exactly to the pinhole, or, for kb, to O(theta^11) ~ 1e-11 px)."""
    model = cameras.get(name)
    pin = cameras.get("pinhole")
    v = model.from_pinhole(1190.0, 1205.0, 515.0, 390.0)
    rng = np.random.default_rng(2)
    ang = rng.uniform(0, math.radians(5), 200)
    az = rng.uniform(0, 2 * math.pi, 200)
    X = np.column_stack([np.sin(ang) * np.cos(az), np.sin(ang) * np.sin(az), np.cos(ang)]) * 2.0
    uv, ok = model.project(v, X)
    uv_pin, _ = pin.project([1190.0, 1205.0, 515.0, 390.0], X)
    assert ok.all()
    assert np.abs(uv - uv_pin).max() < 1e-6
    assert model.pinhole(v) == pytest.approx((1190.0, 1205.0, 515.0, 390.0))


# ---------------------------------------------------------------- model domains


def _boundary_points(zmin_over_rho: float, eps: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Unit points just inside (z/rho = c + eps) and just outside (c - eps) a cone z/rho = c."""
    az = np.linspace(0, 2 * math.pi, 16, endpoint=False)

    def at(c: float) -> np.ndarray:
        s = math.sqrt(1 - c * c)
        return np.column_stack([s * np.cos(az), s * np.sin(az), np.full_like(az, c)])

    return at(zmin_over_rho + eps), at(zmin_over_rho - eps)


@pytest.mark.parametrize("name, values, c", [
    # eucm alpha > 0.5: z >= -(1 - alpha)/alpha * rho with rho = |X| for beta = 1
    ("eucm", [0.7, 1.0, 400, 400, 512, 384], -0.3 / 0.7),
    # ucm xi > 1: z > -rho/xi
    ("ucm", [1.5, 400, 400, 512, 384], -1 / 1.5),
    # ucm xi < 1: z > -xi rho
    ("ucm", [0.4, 400, 400, 512, 384], -0.4),
    # ds: z > -w2 rho, w1 = (1 - alpha)/alpha = 3/7, w2 = (w1 + xi)/sqrt(2 w1 xi + xi^2 + 1)
    ("ds", [400, 400, 512, 384, 0.2, 0.7],
     -(3 / 7 + 0.2) / math.sqrt(2 * 3 / 7 * 0.2 + 0.04 + 1)),
    ("pinhole", [400, 400, 512, 384], 0.0),
    ("radtan", [400, 400, 512, 384, 0, 0, 0, 0, 0], 0.0),
])
def test_domain_boundary_behind_camera(name: str, values: list[float], c: float) -> None:
    """Points just inside the model's domain project validly and round-trip; points just outside
    are flagged, and for the wide-angle models their projection is the image of another ray
    (the model folds there, so reporting them valid would be wrong)."""
    model = cameras.get(name)
    inside, outside = _boundary_points(c)
    uv, ok = model.project(values, inside)
    assert ok.all()
    rays, ok2 = model.unproject(values, uv)
    assert ok2.all() and np.abs(rays - inside).max() < 1e-9
    uv_out, ok_out = model.project(values, outside)
    assert not ok_out.any()
    assert np.isfinite(uv_out).all()
    if c < 0:
        rays_out, ok3 = model.unproject(values, uv_out)
        folded = ok3 & (np.abs(rays_out - outside).max(axis=1) > 1e-6)
        assert folded[ok3].all()


@pytest.mark.parametrize("name, values, r2_max", [
    ("eucm", [0.7, 1.2, 400, 400, 512, 384], 1 / (1.2 * 0.4)),   # 1/(beta (2 alpha - 1))
    ("ucm", [1.5, 400, 400, 512, 384], 1 / (1.5 ** 2 - 1)),      # 1/(xi^2 - 1)
    ("ds", [400, 400, 512, 384, 0.2, 0.7], 1 / 0.4),             # 1/(2 alpha - 1)
])
def test_pixels_outside_image_disc_have_no_ray(name: str, values: list[float],
                                               r2_max: float) -> None:
    model = cameras.get(name)
    az = np.linspace(0, 2 * math.pi, 12, endpoint=False)
    for scale, expect in ((0.999, True), (1.001, False)):
        r = math.sqrt(r2_max * scale)
        q = np.column_stack([512 + 400 * r * np.cos(az), 384 + 400 * r * np.sin(az)])
        rays, ok = model.unproject(values, q)
        assert (ok == expect).all(), (scale, ok)
        if expect:
            uv, ok2 = model.project(values, rays)
            assert ok2.all() and np.abs(uv - q).max() < 1e-6
        else:
            assert (rays == 0).all()


def test_radtan_fold_and_nonconverged_flagged() -> None:
    """Strong barrel k1 = -0.5: r(1 - 0.5 r^2) peaks at r^2 = 2/3 (distorted radius 0.544).
    Points beyond the fold are invalid, and pixels beyond the peak radius have no ray."""
    model = cameras.get("radtan")
    v = [400, 400, 512, 384, -0.5, 0, 0, 0, 0]
    r = np.array([0.5, 0.85, 0.9])  # 0.85^2, 0.9^2 > 2/3
    uv, ok = model.project(v, np.column_stack([r, np.zeros(3), np.ones(3)]))
    assert list(ok) == [True, False, False]
    rd = np.array([0.3, 0.54, 0.55, 0.8])
    rays, ok = model.unproject(v, np.column_stack([512 + 400 * rd, np.full(4, 384.0)]))
    assert list(ok) == [True, True, False, False]
    assert (rays[~ok] == 0).all()


def test_kb_fold_and_behind_camera() -> None:
    """kb with k1 = -0.2: d theta_d/d theta = 1 - 0.6 theta^2 vanishes at theta = 1.29 rad;
    beyond it points are invalid, and so are pixels beyond theta_d(1.29) = 0.86. With the
    tan-like start value theta_d is increasing up to pi, so points behind the camera project."""
    model = cameras.get("kb")
    v = [400, 400, 512, 384, -0.2, 0, 0, 0]
    th = np.array([1.2, 1.35])
    X = np.column_stack([np.sin(th), np.zeros(2), np.cos(th)])
    _, ok = model.project(v, X)
    assert list(ok) == [True, False]
    tmax = math.sqrt(1 / 0.6)
    td_max = tmax * (1 - 0.2 * tmax ** 2)
    _, ok = model.unproject(v, [[512 + 400 * td_max * 0.999, 384], [512 + 400 * td_max * 1.001, 384]])
    assert list(ok) == [True, False]
    wide = model.from_pinhole(400, 400, 512, 384)
    th = np.array([2.0, 3.0])
    X = np.column_stack([np.sin(th), np.zeros(2), np.cos(th)])
    uv, ok = model.project(wide, X)
    assert ok.all()
    rays, ok2 = model.unproject(wide, uv)
    assert ok2.all() and np.abs(rays - X).max() < 1e-9


# ---------------------------------------------------------------- OpenCV cross-checks


def _K(v: np.ndarray) -> np.ndarray:
    return np.array([[v[0], 0, v[2]], [0, v[1], v[3]], [0, 0, 1.0]])


@pytest.mark.parametrize("seed", range(4))
def test_radtan_matches_cv2_project_points(seed: int) -> None:
    """Same formulas in double precision: agreement to 1e-9 px (observed ~1e-12)."""
    rng = np.random.default_rng(seed)
    v = np.array([rng.uniform(800, 1500), rng.uniform(800, 1500), rng.uniform(400, 600),
                  rng.uniform(300, 450), rng.uniform(-0.3, 0.3), rng.uniform(-0.1, 0.1),
                  rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01), rng.uniform(-0.05, 0.05)])
    X = np.column_stack([rng.uniform(-1, 1, (500, 2)), rng.uniform(1, 4, 500)])
    uv, ok = cameras.get("radtan").project(v, X)
    ref, _ = cv2.projectPoints(X.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), _K(v),
                               v[[4, 5, 6, 7, 8]])
    assert ok.sum() > 400
    assert np.abs(ref.reshape(-1, 2) - uv)[ok].max() < 1e-9


@pytest.mark.parametrize("seed", range(4))
def test_kb_matches_cv2_fisheye(seed: int) -> None:
    """Points in front of the camera up to ~80 deg off axis, and a few on the axis: 1e-9 px."""
    rng = np.random.default_rng(seed)
    v = np.array([rng.uniform(800, 1500), rng.uniform(800, 1500), rng.uniform(400, 600),
                  rng.uniform(300, 450), rng.uniform(-0.1, 0.1), rng.uniform(-0.05, 0.05),
                  rng.uniform(-0.01, 0.01), rng.uniform(-0.005, 0.005)])
    X = np.column_stack([rng.uniform(-5, 5, (500, 2)), rng.uniform(0.5, 4, 500)])
    X[:5, :2] = rng.normal(size=(5, 2)) * 1e-9
    X[5] = [0, 0, 1]
    uv, ok = cameras.get("kb").project(v, X)
    ref, _ = cv2.fisheye.projectPoints(X.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), _K(v), v[4:])
    # some random k can fold theta_d before 84 deg (flagged invalid); uv is still the formula's
    assert ok.sum() > 400
    assert np.abs(ref.reshape(-1, 2) - uv).max() < 1e-9


@pytest.mark.parametrize("seed", range(4))
def test_radtan_unproject_matches_cv2_undistort_points(seed: int) -> None:
    """The vectorised Newton inversion against OpenCV's own iterative undistortion (run to
    convergence: 1,000 iterations, eps 1e-16): the undistorted points agree to 1e-9 px (times
    the focal length), and reprojecting our rays with cv2.projectPoints returns the pixels."""
    rng = np.random.default_rng(10 + seed)
    v = np.array([rng.uniform(800, 1500), rng.uniform(800, 1500), rng.uniform(400, 600),
                  rng.uniform(300, 450), rng.uniform(-0.2, 0.1), rng.uniform(-0.05, 0.05),
                  rng.uniform(-0.005, 0.005), rng.uniform(-0.005, 0.005), rng.uniform(-0.02, 0.02)])
    q = np.column_stack([rng.uniform(0, W, 400), rng.uniform(0, H, 400)])
    rays, ok = cameras.get("radtan").unproject(v, q)
    assert ok.all()
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1000, 1e-16)
    ref = cv2.undistortPoints(q.reshape(-1, 1, 2), _K(v), v[[4, 5, 6, 7, 8]], R=None, P=None,
                              criteria=crit).reshape(-1, 2)
    ours = rays[:, :2] / rays[:, 2:3]
    assert np.abs((ours - ref) * v[:2]).max() < 1e-9
    back, _ = cv2.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), _K(v),
                                v[[4, 5, 6, 7, 8]])
    assert np.abs(back.reshape(-1, 2) - q).max() < 1e-9


def test_smallest_positive_root_matches_companion_eigenvalues() -> None:
    """The bracketing root finder of the distortion folds against numpy's companion-matrix
    roots on random polynomials of degree 1-4 (some coefficients zero), to 1e-9 relative."""
    from pixart_cli.cameras.distortion import smallest_positive_root
    rng = np.random.default_rng(3)
    for _ in range(3000):
        deg = int(rng.integers(1, 5))
        c = np.concatenate([[1.0], rng.normal(0, 1, deg) * 10.0 ** rng.uniform(-3, 2, deg)])
        if rng.random() < 0.2:
            c[rng.integers(1, deg + 1)] = 0.0
        cc = np.trim_zeros(c, "b")
        roots = np.roots(cc[::-1]) if len(cc) > 1 else np.zeros(0)
        real = roots[np.abs(roots.imag) <= 1e-9 * np.maximum(1.0, np.abs(roots.real))].real
        want = float(real[real > 0].min()) if (real > 0).any() else math.inf
        got = smallest_positive_root(list(c))
        assert got == want or abs(got - want) <= 1e-9 * abs(want), (c, got, want)


def test_radtan_and_kb_jacobians_match_opencv() -> None:
    """OpenCV returns analytic Jacobians too: with rvec = tvec = 0, d uv/d tvec is d uv/dX.
    Columns: projectPoints [rvec 3, tvec 3, f 2, c 2, dist 5]; fisheye [f 2, c 2, k 4, om 3,
    T 3, alpha 1]. Entries are up to ~1e3 px per unit, so 1e-9 absolute is ~1e-12 relative."""
    rng = np.random.default_rng(4)
    X = np.column_stack([rng.uniform(-1, 1, (200, 2)), rng.uniform(1, 3, 200)])
    v = np.array(TYPICAL["radtan"], dtype=float)
    _, J = cv2.projectPoints(X.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), _K(v), v[[4, 5, 6, 7, 8]])
    J = J.reshape(len(X), 2, -1)
    _, ok, JX, Jp = cameras.get("radtan").project_jacobian(v, X)
    assert ok.all()
    assert np.abs(J[:, :, 3:6] - JX).max() < 1e-9
    assert np.abs(J[:, :, 6:10] - Jp[:, :, :4]).max() < 1e-9
    assert np.abs(J[:, :, 10:] - Jp[:, :, [4, 5, 6, 7, 8]]).max() < 1e-9
    v = np.array(TYPICAL["kb"], dtype=float)
    _, J = cv2.fisheye.projectPoints(X.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), _K(v), v[4:])
    J = J.reshape(len(X), 2, -1)
    _, ok, JX, Jp = cameras.get("kb").project_jacobian(v, X)
    assert ok.all()
    assert np.abs(J[:, :, :8] - Jp).max() < 1e-9
    assert np.abs(J[:, :, 11:14] - JX).max() < 1e-9


def test_mei_tangential_roles_match_opencv() -> None:
    """mei with xi = 0 is radtan with (k1, k2, p1, p2, k3) = (k1, k2, k4, k5, k3)."""
    k1, k2, k3, k4, k5 = -0.1, 0.02, 0.003, 0.002, -0.001
    mei = [0.0, k1, k2, k3, k4, k5, 1200, 1210, 520, 380]
    X = sphere(300, seed=5)
    X[:, 2] = np.abs(X[:, 2]) + 1.0
    uv, _ = cameras.get("mei").project(mei, X)
    ref, _ = cv2.projectPoints(X.reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                               _K(np.array([1200, 1210, 520, 380.0])),
                               np.array([k1, k2, k4, k5, k3]))
    assert np.abs(ref.reshape(-1, 2) - uv).max() < 1e-9


def test_ucm_is_eucm_with_beta_one() -> None:
    """Independent relation: UCM(xi, f) == EUCM(alpha = xi/(1+xi), beta = 1, f/(1+xi))."""
    xi = 0.8
    X = sphere(500, seed=9)
    uv_u, ok_u = cameras.get("ucm").project([xi, 1200, 1210, 520, 380], X)
    a = xi / (1 + xi)
    uv_e, ok_e = cameras.get("eucm").project([a, 1.0, 1200 / (1 + xi), 1210 / (1 + xi), 520, 380], X)
    assert np.array_equal(ok_u, ok_e)
    assert np.abs(uv_u - uv_e)[ok_u].max() < 1e-8


# ---------------------------------------------------------------- properties


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(NAMES), st.floats(0, W - 1), st.floats(0, H - 1),
       st.floats(0.9, 1.1), st.floats(-20, 20))
def test_property_pixel_round_trip(name: str, u: float, v: float, fscale: float,
                                   shift: float) -> None:
    model = cameras.get(name)
    vals = typical(name)
    for i, p in enumerate(model.params):
        if p in ("fx", "fy", "fu", "fv"):
            vals[i] *= fscale
        elif p in ("cx", "cy", "u0", "v0"):
            vals[i] += shift
    rays, ok = model.unproject(vals, [[u, v]])
    assert ok[0]
    uv, ok2 = model.project(vals, rays * 2.0)
    assert ok2[0]
    assert np.abs(uv[0] - [u, v]).max() < 1e-7
