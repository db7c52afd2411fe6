"""What one press would tell the calibration: candidate board poses, their predicted observations
and information (docs/plan.md).

A candidate press is a board pose (floor: flat at one of the rig's board heights, 3-DoF x, y, yaw;
free: hand-held, tilted about the board's own x or y axis, 6-DoF). Each camera that sees all its
LEDs (inside the image, within the LED's cutoff angle) observes 4 points with pixel noise ``s``.
With ``J`` the Jacobian of those pixels over the calibration's parameters (joint layout of
solver/locsigma.py) and ``B`` over the press's own board pose, the press adds the information
``U^T U`` with ``U = (I - B B^+) J / s``: the board pose is marginalised (it is unknown until the
press is solved). The factor ``U`` (r, n) is what the greedy selection uses (Woodbury update of
the covariance).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pixart_cli import geometry
from pixart_cli.solver import locsigma as ls

CUTOFF_DEG = 26.0   # seen within this of the LED axis: the simulator cuts at 30 deg, 4 deg kept in hand
MARGIN_PX = 20.0    # and this far inside the image, so a press near an edge of visibility is not planned on luck


@dataclass
class Candidates:
    """Candidate presses: ``mount`` (M,) str, ``xyz`` (M, 3) board centre, ``yaw`` (M,),
    ``tilt`` (M, 2) about the board's x and y axes, ``T`` (M, 4, 4) T_ref_board."""

    mount: np.ndarray
    xyz: np.ndarray
    yaw: np.ndarray
    tilt: np.ndarray
    T: np.ndarray


def board_pose(xyz: np.ndarray, yaw: float, tilt: np.ndarray, centre_b: np.ndarray) -> np.ndarray:
    """T_ref_board of a board whose centre is at ``xyz``: R = Rz(yaw) Rx(tilt_x) Ry(tilt_y)."""
    R = (geometry.rot_z(yaw) @ geometry.rotvec_to_matrix([tilt[0], 0.0, 0.0])
         @ geometry.rotvec_to_matrix([0.0, tilt[1], 0.0]))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = xyz - R @ centre_b
    return T


def floor_area(cams: list[ls.LocCamera], h: float) -> tuple[np.ndarray, np.ndarray]:
    """Bounding box (lo, hi) of the cameras' footprints at height h."""
    g = ls.floor_grid(cams, h, 0.5)
    return g[:, :2].min(0), g[:, :2].max(0)


def candidates(cams: list[ls.LocCamera], board: np.ndarray, floor_heights: list[float],
               free_heights: list[float], step_m: float = 0.15, tilt_rad: float = 0.5) -> Candidates:
    """The candidate set: floor presses on a ``step_m`` grid at 4 yaws per floor height; free
    presses on a coarser grid, tilted by +-``tilt_rad`` about the board's x or y axis, 2 yaws."""
    centre_b = board.mean(0)
    out: list[tuple[str, np.ndarray, float, np.ndarray]] = []
    for h in floor_heights:
        lo, hi = floor_area(cams, h)
        for x in np.arange(lo[0], hi[0] + 1e-9, step_m):
            for y in np.arange(lo[1], hi[1] + 1e-9, step_m):
                for yaw in (0.0, np.pi / 4, np.pi / 2, 3 * np.pi / 4):
                    out.append(("floor", np.array([x, y, h]), yaw, np.zeros(2)))
    tilts = [np.array(t) for t in ([tilt_rad, 0.0], [-tilt_rad, 0.0], [0.0, tilt_rad], [0.0, -tilt_rad])]
    for h in free_heights:
        lo, hi = floor_area(cams, h)
        for x in np.arange(lo[0], hi[0] + 1e-9, 2 * step_m):
            for y in np.arange(lo[1], hi[1] + 1e-9, 2 * step_m):
                for yaw in (0.0, np.pi / 2):
                    for t in tilts:
                        out.append(("free", np.array([x, y, h]), yaw, t))
    T = np.array([board_pose(p, yaw, t, centre_b) for _, p, yaw, t in out]).reshape(-1, 4, 4)
    return Candidates(np.array([m for m, *_ in out]), np.array([p for _, p, _, _ in out]).reshape(-1, 3),
                      np.array([y for _, _, y, _ in out]), np.array([t for *_, t in out]).reshape(-1, 2), T)


def led_points(T: np.ndarray, board: np.ndarray) -> np.ndarray:
    """(M, L, 3) LED positions in the reference frame."""
    return np.einsum("mij,lj->mli", T[:, :3, :3], board) + T[:, None, :3, 3]


def visible(cam: ls.LocCamera, T: np.ndarray, board: np.ndarray, cutoff_deg: float = CUTOFF_DEG
            ) -> np.ndarray:
    """(M,) bool: the camera sees every LED of each pose (in the image with a margin, within the
    LED's cutoff angle)."""
    X = led_points(T, board)
    M, L = X.shape[:2]
    uv, ok = ls.project(cam, X.reshape(-1, 3))
    ok &= (uv[:, 0] >= MARGIN_PX) & (uv[:, 0] <= cam.width - 1 - MARGIN_PX)
    ok &= (uv[:, 1] >= MARGIN_PX) & (uv[:, 1] <= cam.height - 1 - MARGIN_PX)
    to_cam = cam.T[:3, 3][None, None, :] - X
    to_cam /= np.linalg.norm(to_cam, axis=2, keepdims=True)
    normal = T[:, :3, 2]
    cosang = np.einsum("mli,mi->ml", to_cam, normal)
    ok = ok.reshape(M, L) & (cosang > np.cos(np.radians(cutoff_deg)))
    return np.asarray(ok.all(axis=1))


def _pixels(cam: ls.LocCamera, values: np.ndarray, T_cam: np.ndarray, X: np.ndarray) -> np.ndarray:
    c = ls.LocCamera(cam.name, cam.model, values, T_cam, cam.width, cam.height)
    return ls.project(c, X)[0]


def factors(cams: list[ls.LocCamera], board: np.ndarray, cand: Candidates, noise_px: float,
            free: np.ndarray, cutoff_deg: float = CUTOFF_DEG) -> tuple[np.ndarray, np.ndarray]:
    """(U (M, r, nf), seen (M, C) bool): per candidate the information factor over the ``free``
    (n,) parameters of the joint layout (r = 8 rows per camera, zero rows where unseen)."""
    off = ls.offsets(cams)
    n = off[-1] + cams[-1].n
    M, L = len(cand.T), len(board)
    seen = np.stack([visible(c, cand.T, board, cutoff_deg) for c in cams], axis=1)
    X = led_points(cand.T, board).reshape(-1, 3)
    centre = cand.T[:, :3, :3] @ board.mean(0) + cand.T[:, :3, 3]
    rows = 2 * L
    Jth = np.zeros((M, len(cams) * rows, n))
    Jb = np.zeros((M, len(cams) * rows, 6))
    for i, c in enumerate(cams):
        if not seen[:, i].any():
            continue
        r0 = i * rows
        for k, e in enumerate(ls._steps(c)):
            vp, Tp = ls._perturbed(c, k, e)
            vm, Tm = ls._perturbed(c, k, -e)
            d = (_pixels(c, vp, Tp, X) - _pixels(c, vm, Tm, X)) / (2 * e)
            Jth[:, r0:r0 + rows, off[i] + k] = d.reshape(M, rows)
        q = (X.reshape(M, L, 3) - centre[:, None, :])
        for k in range(6):
            e = 1e-6
            dX = np.zeros((M, L, 3))
            if k < 3:
                dX[:, :, k] = e
            else:
                w = np.zeros(3)
                w[k - 3] = e
                dX = np.cross(w[None, None, :], q)
            up = _pixels(c, c.values, c.T, (X.reshape(M, L, 3) + dX).reshape(-1, 3))
            dn = _pixels(c, c.values, c.T, (X.reshape(M, L, 3) - dX).reshape(-1, 3))
            Jb[:, r0:r0 + rows, k] = ((up - dn) / (2 * e)).reshape(M, rows)
        mask = ~seen[:, i]
        Jth[mask, r0:r0 + rows] = 0.0
        Jb[mask, r0:r0 + rows] = 0.0
    floor = cand.mount == "floor"
    Jb[floor] = Jb[floor][:, :, [0, 1, 0, 0, 0, 5]] * np.array([1, 1, 0, 0, 0, 1])[None, None, :]
    # U = (I - Jb Jb^+) Jth / s
    G = np.einsum("mrk,mrl->mkl", Jb, Jb) + 1e-12 * np.eye(6)[None]
    coef = np.linalg.solve(G, np.einsum("mrk,mrn->mkn", Jb, Jth))
    U = (Jth - np.einsum("mrk,mkn->mrn", Jb, coef)) / noise_px
    return U[:, :, free], seen
