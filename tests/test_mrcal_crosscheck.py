"""pixart's solver against mrcal (an independent implementation) on the same chessboard problem.

mrcal (Debian's python3-mrcal, system python only) runs through bench/mrcal_driver.py in a
subprocess; both solvers start from the same seed and minimise the same cost (equal weights, no
regularisation, no outlier rejection, camera 0 = reference), so they must land on the same minimum.
See docs/mrcal_crosscheck.md.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bench import bench_mrcal as bm

_REASON = bm.mrcal_unavailable()

pytestmark = [
    pytest.mark.skipif(_REASON is not None, reason=f"mrcal cross-check: {_REASON}"),
]

NOISE = 0.3


@pytest.fixture(scope="module")
def crosscheck(tmp_path_factory: pytest.TempPathFactory) -> dict:
    from pixart_cli import cameras

    cb = bm.chessboard_problem(n_cameras=2, n_frames=15, seed=3, noise_px=NOISE, model="radtan")
    rng = np.random.default_rng(7)
    rays, _ = cameras.get("radtan").unproject(cb.values[0], bm.image_grid(8, 6))
    check = rays / rays[:, 2:] * rng.uniform(0.3, 3.0, (len(rays), 1))     # camera-frame points
    payload = bm.to_mrcal(cb, check_points=check)
    mr, _ = bm.run_mrcal(payload, Path(tmp_path_factory.mktemp("mrcal")))
    seed = bm.seed_rms_px(cb.problem)
    sol, _ = bm.solve_pixart(cb, covariance=True)
    return {"cb": cb, "mr": mr, "sol": sol, "check": check, "cmp": bm.compare(cb, sol, mr),
            "seed_rms": seed}


def test_lens_model_mapping_matches_mrcal_project(crosscheck: dict) -> None:
    # our radtan with mrcal's final OPENCV5 values must reproduce mrcal.project: the same formula
    # in float64 on ~1000 px coordinates agrees to ~1e-10 px; 1e-6 px leaves room for the order
    # of floating-point operations, while a swapped coefficient would be off by >> 1e-3 px.
    from pixart_cli import cameras
    mdl = cameras.get("radtan")
    for c, v in enumerate(crosscheck["mr"]["intrinsics"]):
        uv, ok = mdl.project(v, crosscheck["check"])
        assert ok.all()
        np.testing.assert_allclose(uv, np.array(crosscheck["mr"]["check_uv"][c]), atol=1e-6)


def test_same_initial_values(crosscheck: dict) -> None:
    # the seed converted to mrcal's conventions (rt_cam_ref, frames_rt_toref, OPENCV5) reprojects
    # exactly as ours does: a wrong inverse or rt order would change this many-pixel figure by far
    # more than 1e-9 relative (it is tens of px off the 0.42 px optimum)
    assert crosscheck["seed_rms"] > 2.0
    assert crosscheck["mr"]["rms_px_seed"] == pytest.approx(crosscheck["seed_rms"], rel=1e-9)


def test_rms_conventions(crosscheck: dict) -> None:
    mr = crosscheck["mr"]
    # no regularisation and weight 1: mrcal's measurements are exactly the 2N pixel residuals, and
    # its reported figure sqrt(|x|^2 / 2N) is our per-point rms_px / sqrt(2)
    assert mr["n_measurements"] == 2 * mr["n_points"]
    assert mr["rms_mrcal"] * math.sqrt(2) == pytest.approx(mr["rms_px"], rel=1e-9)
    assert mr["rms_px_reprojected"] == pytest.approx(mr["rms_px"], rel=1e-9)
    # per-point rms of 2-D Gaussian noise of 0.3 px per coordinate is 0.3*sqrt(2) = 0.424 px,
    # times sqrt(1 - 114 params / 3500 residuals) = 0.98 at the fit; its sampling spread is ~1.2 %
    # (1/sqrt(2*3500)), so [0.90, 1.03] x 0.424 holds for any sane fit and fails for a wrong
    # residual or sigma convention (a factor sqrt(2))
    assert 0.90 * NOISE * math.sqrt(2) < mr["rms_px"] < 1.03 * NOISE * math.sqrt(2)


def test_same_rms(crosscheck: dict) -> None:
    # the criterion: the same final rms_px within 1 %
    r_px = bm.rms_px(crosscheck["sol"])
    assert abs(r_px - crosscheck["mr"]["rms_px"]) < 0.01 * crosscheck["mr"]["rms_px"]


def test_same_intrinsics_over_the_image(crosscheck: dict) -> None:
    cmp = crosscheck["cmp"]
    # Both minimise the same cost, so they differ only by where each stopped: with pixart's
    # ftol 1e-10 on a cost of ~1750 (whitened, 1/2 sum r^2) the parameters sit within
    # sqrt(2 * 1e-10 * 1750) ~ 6e-4 sigma of the minimum (mrcal's stopping rule is similar; the
    # measured difference is ~5e-6 px). Allow 1 % of the reported projection sigma at each grid
    # point (pixart's covariance of that camera's intrinsics, median ~1.3 px here) and at most
    # 0.003 px (1 % of the 0.3 px noise): far above stopping noise, far below any real disagreement.
    assert np.all(cmp.proj_sigma > 0)
    assert np.all(cmp.proj_ratio_max < 0.01), cmp.proj_ratio_max
    assert np.all(cmp.proj_max < 0.003), cmp.proj_max
    # and the common answer is right: the true model lies within 5 sigma at every grid point
    # (max over 192 correlated grid points of |z|, measured 1.0-1.3; 5 would be a real failure)
    assert np.all(cmp.truth_ratio_max < 5.0), cmp.truth_ratio_max


def test_same_extrinsics_and_frames(crosscheck: dict) -> None:
    from pixart_cli.geometry import rotation_difference
    cmp = crosscheck["cmp"]
    # camera 1 against camera 0 (the reference of both): same 1 %-of-sigma argument as above
    assert cmp.pos_sigma_mm[1] > 0 and cmp.rot_sigma_deg[1] > 0
    assert cmp.pos_mm[1] < 0.01 * cmp.pos_sigma_mm[1]
    assert cmp.rot_deg[1] < 0.01 * cmp.rot_sigma_deg[1]
    # mrcal's frames_rt_toref are our T_ref_board; board poses have ~0.1-1 mm sigma at 0.5-1 m,
    # so 0.01 mm / 1e-4 rad is again far below the statistics and far above stopping noise
    T_px = crosscheck["sol"].problem.sequences[0].T
    T_mr = np.array([bm._T_from_mrcal(rt) for rt in crosscheck["mr"]["frames_rt_toref"]])
    assert np.abs(T_px[:, :3, 3] - T_mr[:, :3, 3]).max() < 1e-5
    ang = np.linalg.norm(rotation_difference(T_px[:, :3, :3], T_mr[:, :3, :3]), axis=-1)
    assert ang.max() < 1e-4
