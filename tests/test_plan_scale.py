"""pixart plan's compact candidate factors: the information of a press seen by several cameras
equals a direct computation over the whole joint layout (pixels of every seen camera, numerical
Jacobians, the board pose projected out by least squares), and the 16-camera grid plans within a
few hundred MB (issue 14)."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from pixart_cli import geometry, io
from pixart_cli.models.rig import Rig
from pixart_cli.plan import info, stage
from pixart_cli.solver import locsigma as ls
from tests.conftest import SAMPLES


def _direct_information(st: stage.PlanState, board: np.ndarray, m: int, seen: np.ndarray) -> np.ndarray:
    cams = st.cams
    T0 = st.cand.T[m]
    floor = st.cand.mount[m] == "floor"
    centre = T0[:3, :3] @ board.mean(0) + T0[:3, 3]

    def pixels(cs: list[ls.LocCamera], T: np.ndarray) -> np.ndarray:
        X = board @ T[:3, :3].T + T[:3, 3]
        return np.concatenate([ls.project(c, X)[0].ravel() for c, s in zip(cs, seen, strict=True) if s])

    n = sum(c.n for c in cams)
    J = np.zeros((2 * len(board) * int(seen.sum()), n))
    k0 = 0
    for i, c in enumerate(cams):
        for k, e in enumerate(ls._steps(c)):
            up, dn = list(cams), list(cams)
            up[i] = ls.LocCamera(c.name, c.model, *ls._perturbed(c, k, e), c.width, c.height)
            dn[i] = ls.LocCamera(c.name, c.model, *ls._perturbed(c, k, -e), c.width, c.height)
            J[:, k0 + k] = (pixels(up, T0) - pixels(dn, T0)) / (2 * e)
        k0 += c.n
    B = []
    for k in ([0, 1, 5] if floor else range(6)):
        cols = []
        for sgn in (1, -1):
            d = np.zeros(6)
            d[k] = sgn * 1e-6
            G = np.eye(4)
            G[:3, :3] = geometry.rotvec_to_matrix(d[3:])
            G[:3, 3] = d[:3] + centre - G[:3, :3] @ centre   # about the board centre
            cols.append(pixels(cams, G @ T0))
        B.append((cols[0] - cols[1]) / 2e-6)
    Bm = np.array(B).T
    P = np.eye(len(J)) - Bm @ np.linalg.pinv(Bm)
    Info = J.T @ P @ J / st.noise_px ** 2
    return Info[np.ix_(st.free, st.free)]


def test_compact_factors_are_the_direct_information() -> None:
    rig = io.read_model(SAMPLES / "rig.json", Rig)
    rig.board.height_m = 0.45
    rig.board.heights_m = [0.45, 0.9]
    st = stage.prepare(rig, None, [0.45])
    board = np.asarray(rig.board.points_m)
    fac = info.factors(st.cams, board, st.cand, st.noise_px, st.free)
    nf = int(st.free.sum())
    checked = 0
    for mount in ("floor", "free"):
        for n_seen in (1, 2, 3):
            ms = np.flatnonzero((fac.seen.sum(1) == n_seen) & (st.cand.mount == mount))
            if not len(ms):
                continue
            m = int(ms[len(ms) // 2])
            U = fac.dense(m, nf)
            mine = U.T @ U
            ref = _direct_information(st, board, m, fac.seen[m])
            # central differences of both: agreement to ~1e-8 of the information's size
            assert np.linalg.norm(mine - ref) < 1e-6 * np.linalg.norm(ref)
            checked += 1
    assert checked >= 4


@pytest.mark.slow
def test_sixteen_cameras_plan_in_a_few_hundred_mb() -> None:
    from pixart_cli.simulate import stage as simulate

    rig = simulate.preset("ceiling16")
    rig.board.height_m = 0.45
    rig.board.heights_m = [0.45, 0.9]
    tracemalloc.start()
    plan, st = stage.run(rig, None, heights_m=[0.15, 0.45, 0.9], n=3)
    peak = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    print(f"16 cameras: {len(st.cand.T)} candidates, peak traced {peak:.0f} MB")
    assert len(plan.presses) == 3 and peak < 400
