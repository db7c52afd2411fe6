"""Robust rigid alignment and drift judgement of two calibrations (nightly/drift.py, the weighted
solve.relative.rigid_fit it uses), on constructed camera sets."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pixart_cli.models.nightly import NightlyGates
from pixart_cli.models.result import ResultCamera
from pixart_cli.nightly.drift import compare, fit, pose_set
from pixart_cli.solve.relative import FLOOR4, RIGID6, rigid_fit


def _cam(name: str, T: np.ndarray, sp: float = 0.002, sr: float = 0.001) -> ResultCamera:
    return ResultCamera(name=name, camera_id=None, model="eucm", values=[0.5, 1, 1200, 1200, 512, 384],
                        sigma=[None] * 6, T_ref_cam=T.tolist(), rms_px=0.3, n_observations=50,
                        position_sigma_m=[sp, sp, 2 * sp], rotation_sigma_rad=[sr] * 3)


def _T(rotvec: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def _ceiling(n_side: int = 2, spacing: float = 1.0) -> list[np.ndarray]:
    """Cameras on a grid at 2.6-2.8 m looking down (z axis of the camera towards the floor)."""
    poses = []
    rng = np.random.default_rng(3)
    for i in range(n_side):
        for j in range(n_side):
            down = np.array([np.pi, 0.0, 0.0]) + rng.normal(0, 0.05, 3)
            poses.append(_T(down, np.array([i * spacing, j * spacing, 2.6 + 0.2 * rng.random()])))
    return poses


def _apply(G: np.ndarray, poses: list[np.ndarray]) -> list[np.ndarray]:
    return [G @ T for T in poses]


GATES = NightlyGates(drift_mm=10.0, drift_deg=0.5, drift_sigmas=4.0)


def test_weighted_rigid_fit_recovers_a_known_motion() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, 3))
    Ra = Rotation.random(5, random_state=1).as_matrix()
    G = _T(np.array([0.1, -0.2, 0.3]), np.array([0.5, -1.0, 2.0]))
    b = a @ G[:3, :3].T + G[:3, 3]
    Rb = np.einsum("ij,njk->nik", G[:3, :3], Ra)
    # exact data: any positive weights give the motion back to rounding (1e-10 is ~1e5 eps)
    Gf = rigid_fit(a, Ra, b, Rb, 1.0, wp=rng.uniform(0.1, 10, 5), wr=rng.uniform(0.1, 10, 5))
    assert np.allclose(Gf, G, atol=1e-10)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_weighted_rigid_fit_matches_scipy_align_vectors(seed: int) -> None:
    """The weighted objective sum wp |pb - (R pa + t)|^2 + l^2/2 sum wr |Rb - R Ra|_F^2 is a
    weighted Wahba problem over the wp-centred positions and the columns of the orientations;
    scipy's align_vectors solves that independently (quaternion method)."""
    rng = np.random.default_rng(seed)
    n, ell = 6, 1.7
    pa = rng.normal(size=(n, 3))
    Ra = Rotation.random(n, random_state=seed).as_matrix()
    G = _T(rng.normal(0, 0.5, 3), rng.normal(0, 1, 3))
    pb = pa @ G[:3, :3].T + G[:3, 3] + rng.normal(0, 0.05, (n, 3))     # noisy: weights matter
    Rb = np.einsum("ij,njk->nik", G[:3, :3], Ra) @ Rotation.from_rotvec(
        rng.normal(0, 0.05, (n, 3))).as_matrix()
    wp, wr = rng.uniform(0.1, 10, n), rng.uniform(0.1, 10, n)
    Gf = rigid_fit(pa, Ra, pb, Rb, ell, wp=wp, wr=wr)
    w = wp / wp.sum()
    ca, cb = w @ pa, w @ pb
    va = np.concatenate([pa - ca, Ra.transpose(0, 2, 1).reshape(-1, 3)])   # Ra columns
    vb = np.concatenate([pb - cb, Rb.transpose(0, 2, 1).reshape(-1, 3)])
    weights = np.concatenate([wp, np.repeat(0.5 * ell * ell * wr, 3)])
    ref, _ = Rotation.align_vectors(vb, va, weights)
    # both are the exact optimum of one well-conditioned problem: agree to ~1e-9
    assert np.allclose(Gf[:3, :3], ref.as_matrix(), atol=1e-9)
    assert np.allclose(Gf[:3, 3], cb - ref.as_matrix() @ ca, atol=1e-9)
    # and the unweighted fit is a different one here (so the weights are really used)
    assert not np.allclose(rigid_fit(pa, Ra, pb, Rb, ell)[:3, :3], Gf[:3, :3], atol=1e-6)


@pytest.mark.parametrize("removed", [RIGID6, FLOOR4])
def test_unit_weights_are_the_unweighted_fit(removed: tuple[str, ...]) -> None:
    rng = np.random.default_rng(5)
    pa, pb = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    Ra, Rb = Rotation.random(4, random_state=2).as_matrix(), Rotation.random(4, random_state=3).as_matrix()
    ones = np.ones(4)
    assert np.allclose(rigid_fit(pa, Ra, pb, Rb, 0.8, removed, wp=ones, wr=ones),
                       rigid_fit(pa, Ra, pb, Rb, 0.8, removed), atol=1e-12)


def test_drift_fit_ignores_a_camera_of_zero_rotation_and_tiny_position_weight() -> None:
    """nightly.drift.fit's objective (sum wp |dp|^2 + sum wr |dR|_F^2): a camera knocked 5 cm and
    10 deg but given ~no weight leaves the others' alignment exact (to 1e-6 m: its 1e-9 share
    of a 5 cm error is 5e-11 m; the rest is rounding)."""
    old_T = _ceiling(2)
    G = _T(np.array([0.01, -0.02, 0.03]), np.array([0.02, 0.01, -0.03]))
    new_T = _apply(G, old_T)
    new_T[1] = _T(Rotation.from_matrix(new_T[1][:3, :3]).as_rotvec() + [0.0, 0.0, 0.17],
                  new_T[1][:3, 3] + [0.05, 0.0, 0.0])
    old, new = pose_set([_cam(f"c{i}", T) for i, T in enumerate(old_T)]), \
        pose_set([_cam(f"c{i}", T) for i, T in enumerate(new_T)])
    wp, wr = np.array([1.0, 1e-9, 1.0, 1.0]), np.array([1.0, 0.0, 1.0, 1.0])
    R, t = fit(old, new, np.ones(4, dtype=bool), wp, wr)
    assert np.allclose(R, G[:3, :3], atol=1e-6) and np.allclose(t, G[:3, 3], atol=1e-6)


def test_nightly_stage_exports_only_its_own_names() -> None:
    """nightly.stage's __all__ lists what it defines; the store's and drift's names are imported
    from nightly.store / nightly.drift (no re-exports to keep in step)."""
    from pixart_cli.nightly import stage as nightly

    for name in nightly.__all__:
        assert getattr(nightly, name).__module__ == nightly.__name__ if callable(
            getattr(nightly, name)) else True, name
    assert not {"compare", "pose_set", "NightlyLock", "read_history", "switch_current"} & set(
        nightly.__all__)


@pytest.mark.parametrize("n_side", [2, 3])
def test_identical_rigs_up_to_a_frame_change_show_no_drift(n_side: int) -> None:
    old = _ceiling(n_side)
    # The new solve's frame differs by a few mm and a few mrad (what soft priors allow).
    G = _T(np.array([0.002, -0.003, 0.004]), np.array([0.004, -0.006, 0.003]))
    new = _apply(G, old)
    drifts = compare([_cam(f"c{i}", T) for i, T in enumerate(old)],
                     [_cam(f"c{i}", T) for i, T in enumerate(new)], GATES)
    assert len(drifts) == n_side**2
    assert not any(d.moved for d in drifts)
    assert max(d.drift_mm for d in drifts) < 1e-6 and max(d.drift_deg for d in drifts) < 1e-6


@pytest.mark.parametrize("victim", [0, 2, 3])
def test_one_moved_camera_is_found_and_only_it(victim: int) -> None:
    rng = np.random.default_rng(victim)
    old = _ceiling(2)
    G = _T(np.array([0.001, 0.002, -0.003]), np.array([0.003, 0.002, -0.004]))
    new = _apply(G, old)
    # noise of the size of the sigmas on every camera, and a 20 mm knock on the victim
    new = [_T(Rotation.from_matrix(T[:3, :3]).as_rotvec() + rng.normal(0, 0.0007, 3),
              T[:3, 3] + rng.normal(0, 0.0015, 3)) for T in new]
    new[victim][:3, 3] += np.array([0.02, 0.0, 0.0])
    drifts = compare([_cam(f"c{i}", T) for i, T in enumerate(old)],
                     [_cam(f"c{i}", T) for i, T in enumerate(new)], GATES)
    moved = [d.camera for d in drifts if d.moved]
    assert moved == [f"c{victim}"]
    d = drifts[victim]
    # the alignment must not absorb the knock: a plain (non-robust) fit on 4 cameras would spread
    # it, leaving ~15 mm on the victim; the robust one gives back 20 mm within the noise (~5 mm)
    assert 15.0 < d.drift_mm < 25.0 and not d.in_alignment
    assert all(x.drift_mm < 8.0 for x in drifts if x.camera != d.camera)


def test_a_turned_camera_is_found_by_angle() -> None:
    old = _ceiling(2)
    new = [T.copy() for T in old]
    new[1][:3, :3] = Rotation.from_rotvec([0.0, 0.0, np.radians(1.5)]).as_matrix() @ new[1][:3, :3]
    drifts = compare([_cam(f"c{i}", T) for i, T in enumerate(old)],
                     [_cam(f"c{i}", T) for i, T in enumerate(new)], GATES)
    assert [d.camera for d in drifts if d.moved] == ["c1"]
    assert drifts[1].drift_deg == pytest.approx(1.5, abs=0.01)


def test_a_move_within_sigma_is_not_reported_even_above_the_mm_threshold() -> None:
    old = _ceiling(2)
    new = [T.copy() for T in old]
    new[2][:3, 3] += [0.015, 0.0, 0.0]  # 5.3 combined sigmas with the tight set
    loose = [_cam(f"c{i}", T, sp=0.02) for i, T in enumerate(old)]  # 20-40 mm sigmas: not news
    drifts = compare(loose, [_cam(f"c{i}", T, sp=0.02) for i, T in enumerate(new)], GATES)
    assert not any(d.moved for d in drifts)
    tight = compare([_cam(f"c{i}", T) for i, T in enumerate(old)],
                    [_cam(f"c{i}", T) for i, T in enumerate(new)], GATES)
    assert [d.camera for d in tight if d.moved] == ["c2"]


def test_only_common_cameras_are_judged() -> None:
    old = _ceiling(2)
    drifts = compare([_cam(f"c{i}", T) for i, T in enumerate(old)],
                     [_cam(f"c{i}", T) for i, T in enumerate(old[:3])], GATES)
    assert [d.camera for d in drifts] == ["c0", "c1", "c2"]


def _with_frame(poses: list[np.ndarray], rel_m: float, rel_rad: float, *,
                relative: bool = True) -> list[ResultCamera]:
    """Cameras as a solve anchored only by soft pose priors reports them: absolute sigmas of
    ~60 mm / 0.1 rad (mostly the frame's own uncertainty) and, with ``relative``, the relative
    sigmas the solve computes with the common rigid motion removed."""
    cams = [_cam(f"c{i}", T, sp=0.06, sr=0.1) for i, T in enumerate(poses)]
    for cam in cams:
        if relative:
            cam.relative_position_sigma_m = [rel_m] * 3
            cam.relative_rotation_sigma_rad = [rel_rad] * 3
    return cams


def test_relative_sigmas_are_used_when_present() -> None:
    poses = _ceiling(2)
    ps = pose_set(_with_frame(poses, rel_m=0.001, rel_rad=0.0005))
    assert np.allclose(ps.sp, 0.001) and np.allclose(ps.sr, 0.0005)
    old = pose_set(_with_frame(poses, 0.001, 0.0005, relative=False))   # an older result.json
    assert np.allclose(old.sp[:, 0], 0.06) and np.allclose(old.sr, 0.1)


def test_a_knock_hidden_by_the_frame_sigma_is_found_with_the_relative_sigmas() -> None:
    old = _ceiling(2)
    new = [T.copy() for T in old]
    new[3][:3, 3] += [0.0, 0.02, 0.0]
    # absolute sigmas (~6 cm in x, y) make a 2 cm knock look like noise ...
    a = _with_frame(old, 0.001, 0.0005, relative=False)
    b = _with_frame(new, 0.001, 0.0005, relative=False)
    assert not any(d.moved for d in compare(a, b, GATES))
    # ... the relative ones (1 mm per solve, 1.4 mm combined) make it ~14 sigma, and only c3
    drifts = compare(_with_frame(old, 0.001, 0.0005), _with_frame(new, 0.001, 0.0005), GATES)
    assert [d.camera for d in drifts if d.moved] == ["c3"] and drifts[3].significance > 10


# --------------------------------------------------------------------------------------------------
# the gate itself: a camera moved by 3.5 and 4.5 combined sigmas, on both sides of drift_sigmas 4

EDGE = NightlyGates(drift_mm=0.0, drift_deg=0.0, drift_sigmas=4.0)   # only the sigma gate decides


def _moved_by(k: float, sp: float = 0.002, victim: int = 2,
              axis: int = 0) -> tuple[list[ResultCamera], list[ResultCamera], float]:
    """(old, new, combined sigma along the move m): exact rigs up to a frame change, one camera
    moved by ``k`` combined sigmas sqrt(sp_old^2 + sp_new^2) along ``axis`` (both nights report
    the same relative sigmas, so the new night's sigma alone is 1/sqrt(2) of the combined one)."""
    old = _ceiling(3)
    G = _T(np.array([0.001, -0.002, 0.002]), np.array([0.003, -0.002, 0.001]))
    new = _apply(G, old)
    per_axis = np.array([sp, sp, 2 * sp])
    combined = float(np.hypot(per_axis[axis], per_axis[axis]))
    d = np.zeros(3)
    d[axis] = k * combined
    new[victim][:3, 3] += G[:3, :3] @ d
    a = [_cam(f"c{i}", T, sp=sp) for i, T in enumerate(old)]
    b = [_cam(f"c{i}", T, sp=sp) for i, T in enumerate(new)]
    return a, b, combined


@pytest.mark.parametrize("axis", [0, 2])
def test_a_move_of_4_5_combined_sigmas_is_flagged_with_its_size_and_sigma(axis: int) -> None:
    """4.5 sigmas: above the gate. A gate 1.41x too loose (e.g. sigmas added instead of combined
    in quadrature: 2 sp instead of sqrt(2) sp) would make it 3.2 and miss it."""
    old, new, combined = _moved_by(4.5, axis=axis)
    drifts = compare(old, new, EDGE)
    assert [d.camera for d in drifts if d.moved] == ["c2"]
    d = drifts[2]
    # the other 8 cameras are exact: the robust fit leaves c2 out and gives its move back whole
    assert not d.in_alignment and d.significance == pytest.approx(4.5, abs=0.01)
    assert d.drift_mm == pytest.approx(4.5 * combined * 1000, rel=1e-3)
    assert d.sigma_mm == pytest.approx(combined * 1000, rel=1e-3)     # sigma along the move
    assert all(x.significance < 0.01 for x in drifts if x.camera != "c2")


@pytest.mark.parametrize("axis", [0, 2])
def test_a_move_of_3_5_combined_sigmas_is_not_flagged(axis: int) -> None:
    """3.5 sigmas: below the gate. Judged against the new night's sigma alone (the combined sigma
    of the two nights replaced by one, 1.41x too strict) it would be 4.95 sigma and flagged."""
    old, new, combined = _moved_by(3.5, axis=axis)
    drifts = compare(old, new, EDGE)
    assert not any(d.moved for d in drifts)
    # below the gate the camera joins the alignment, which absorbs a little of the move
    assert 2.5 < drifts[2].significance < 3.6


def test_the_combined_sigma_is_what_the_gate_uses() -> None:
    """The same 3.5-sigma move with the new night 3x more precise than the old one: the combined
    sigma is then dominated by the old night (sqrt(1 + 1/9) sp_old), still not flagged; a gate
    using only the new night's sigma would call it ~10 sigma."""
    old, new, _ = _moved_by(3.5)
    for cam in new:
        cam.position_sigma_m = [x / 3 for x in (cam.position_sigma_m or [])]
    # c2 moved 3.5 * sqrt(2) sp = 4.95 sp; combined sqrt(1 + 1/9) sp = 1.054 sp: 4.7 sigma now
    drifts = compare(old, new, EDGE)
    assert [d.camera for d in drifts if d.moved] == ["c2"]
    assert drifts[2].significance == pytest.approx(3.5 * np.sqrt(2) / np.sqrt(1 + 1 / 9), abs=0.02)


def _with_intrinsic(cam: ResultCamera, index: int, delta: float, sigma: float | None) -> ResultCamera:
    c = cam.model_copy(deep=True)
    c.params = ["alpha", "beta", "fu", "fv", "u0", "v0"]
    c.values[index] += delta
    c.sigma = [sigma] * 6
    return c


@pytest.mark.parametrize("k,flagged", [(3.5, False), (4.5, True)])
def test_intrinsics_changed_beyond_their_combined_sigma_are_flagged(k: float, flagged: bool) -> None:
    poses = _ceiling(2)
    s = 1.5                                             # px, each night
    old = [_with_intrinsic(_cam(f"c{i}", T), 2, 0.0, s) for i, T in enumerate(poses)]
    new = [_with_intrinsic(_cam(f"c{i}", T), 2, k * s * np.sqrt(2) if i == 1 else 0.0, s)
           for i, T in enumerate(poses)]
    drifts = compare(old, new, GATES)
    assert drifts[1].intrinsics_changed == (["fu"] if flagged else [])
    assert drifts[1].intrinsics_significance == pytest.approx(k, abs=0.01)
    assert all(d.intrinsics_changed == [] and d.intrinsics_significance == 0 for d in drifts
               if d.camera != "c1")
    assert not any(d.moved for d in drifts)             # the poses did not change
    # a held (sigma-less) intrinsic is not judged, however far it moved
    held = [_with_intrinsic(c, 2, 50.0, None) for c in new]
    drifts = compare(old, held, GATES)
    assert all(d.intrinsics_changed == [] and d.intrinsics_significance is None for d in drifts)
