"""What one press would tell the calibration: candidate board poses, their predicted observations
and information (docs/plan.md).

A candidate press is a board pose (floor: flat at one of the rig's board heights, 3-DoF x, y, yaw;
free: hand-held, tilted about the board's own x or y axis, 6-DoF). Each camera that sees all its
LEDs (inside the image, within the LED's cutoff angle) observes 4 points with pixel noise ``s``.
With ``J`` the Jacobian of those pixels over the calibration's parameters (joint layout of
solver/locsigma.py) and ``B`` over the press's own board pose, the press adds the information
``U^T U`` with ``U = (I - B B^+) J / s``: the board pose is marginalised (it is unknown until the
press is solved). The factor ``U`` is what the greedy selection uses (Woodbury update of the
covariance); it is kept compact (the rows and columns of the cameras that see the press).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pixart_cli import geometry
from pixart_cli.solver import locsigma as ls

CUTOFF_DEG = 26.0   # seen within this of the LED axis: the simulator cuts at 30 deg, 4 deg kept in hand
FLOOR_DOF = np.array([1.0, 1.0, 0.0, 0.0, 0.0, 1.0])   # a flat press's own pose: x, y, yaw free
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

    def take(self, keep: np.ndarray) -> Candidates:
        return Candidates(self.mount[keep], self.xyz[keep], self.yaw[keep], self.tilt[keep], self.T[keep])


def seen_by(cams: list[ls.LocCamera], cand: Candidates, board: np.ndarray, cutoff_deg: float = CUTOFF_DEG
            ) -> np.ndarray:
    """(M, C) bool: which cameras see every LED of each candidate."""
    return np.stack([visible(c, cand.T, board, cutoff_deg) for c in cams], axis=1)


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


@dataclass
class Factors:
    """Per candidate the information factor over the free parameters, compactly: ``U`` (M, r, k)
    with r = 8 rows per seen camera and k the seen cameras' parameter columns (zero padded), whose
    columns are the free parameters ``cols`` (M, k) (padding: column 0 with a zero factor);
    ``seen`` (M, C) bool. A candidate's information is ``U[m].T @ U[m]`` on ``cols[m]``."""

    U: np.ndarray
    cols: np.ndarray
    seen: np.ndarray

    def dense(self, m: int, nf: int) -> np.ndarray:
        """The factor of candidate ``m`` over all ``nf`` free parameters (r, nf)."""
        out = np.zeros((self.U.shape[1], nf))
        np.add.at(out.T, self.cols[m], self.U[m].T)
        return out

    def take(self, keep: np.ndarray) -> Factors:
        return Factors(self.U[keep], self.cols[keep], self.seen[keep])


def _camera_jacobians(c: ls.LocCamera, X: np.ndarray, centre: np.ndarray, L: int
                      ) -> tuple[np.ndarray, np.ndarray]:
    """(d pixels / d camera parameters (M, 2L, n), d pixels / d board pose (M, 2L, 6)) of the LEDs
    X (M*L, 3) whose boards are centred at ``centre`` (M, 3)."""
    M = len(centre)
    Jth = np.zeros((M, 2 * L, c.n))
    for k, e in enumerate(ls._steps(c)):
        vp, Tp = ls._perturbed(c, k, e)
        vm, Tm = ls._perturbed(c, k, -e)
        Jth[:, :, k] = ((_pixels(c, vp, Tp, X) - _pixels(c, vm, Tm, X)) / (2 * e)).reshape(M, 2 * L)
    Xm = X.reshape(M, L, 3)
    q = Xm - centre[:, None, :]
    Jb = np.zeros((M, 2 * L, 6))
    for k in range(6):
        e = 1e-6
        if k < 3:
            dX = np.zeros((M, L, 3))
            dX[:, :, k] = e
        else:
            w = np.zeros(3)
            w[k - 3] = e
            dX = np.cross(w[None, None, :], q)
        up = _pixels(c, c.values, c.T, (Xm + dX).reshape(-1, 3))
        dn = _pixels(c, c.values, c.T, (Xm - dX).reshape(-1, 3))
        Jb[:, :, k] = ((up - dn) / (2 * e)).reshape(M, 2 * L)
    return Jth, Jb


def factors(cams: list[ls.LocCamera], board: np.ndarray, cand: Candidates, noise_px: float,
            free: np.ndarray, cutoff_deg: float = CUTOFF_DEG, chunk: int = 2000,
            seen: np.ndarray | None = None) -> Factors:
    """The information factors of every candidate (module docstring), ``chunk`` candidates at a
    time so the memory is that of the compact factors (a few seen cameras each), not of every
    camera's rows over every parameter. ``seen`` (M, C): which cameras observed each press (presses
    already made), instead of the visibility model."""
    off = ls.offsets(cams)
    fidx = np.cumsum(free) - 1                       # joint layout -> free index
    L = len(board)
    if seen is None:
        seen = seen_by(cams, cand, board, cutoff_deg)
    smax = max(int(seen.sum(1).max()) if len(seen) else 1, 1)
    w = max(c.n for c in cams)
    r, k = 2 * L * smax, w * smax
    M = len(cand.T)
    U = np.zeros((M, r, k))
    cols = np.zeros((M, k), dtype=np.int64)
    slot = np.cumsum(seen, axis=1) - 1               # a camera's place among the seen ones
    for a in range(0, M, chunk):
        b = min(M, a + chunk)
        T = cand.T[a:b]
        X = led_points(T, board).reshape(-1, 3)
        centre = T[:, :3, :3] @ board.mean(0) + T[:, :3, 3]
        Jth = np.zeros((b - a, r, k))
        Jb = np.zeros((b - a, r, 6))
        colfree = np.zeros((b - a, k), dtype=bool)
        for i, c in enumerate(cams):
            mi = np.flatnonzero(seen[a:b, i])
            if not len(mi):
                continue
            jt, jb = _camera_jacobians(c, X.reshape(b - a, L, 3)[mi].reshape(-1, 3), centre[mi], L)
            sl = slot[a:b, i][mi]
            for j in np.unique(sl):
                g = mi[sl == j]
                h = sl == j
                Jth[g, 2 * L * j:2 * L * (j + 1), w * j:w * j + c.n] = jt[h]
                Jb[g, 2 * L * j:2 * L * (j + 1)] = jb[h]
                jcols = off[i] + np.arange(c.n)
                cols[a + g, w * j:w * j + c.n] = np.where(free[jcols], fidx[jcols], 0)
                colfree[g, w * j:w * j + c.n] = free[jcols]
        floor = cand.mount[a:b] == "floor"
        Jb[floor] = Jb[floor] * FLOOR_DOF[None, None, :]
        # U = (I - Jb Jb^+) Jth / s: the press's own board pose marginalised
        G = np.einsum("mrk,mrl->mkl", Jb, Jb) + 1e-12 * np.eye(6)[None]
        coef = np.linalg.solve(G, np.einsum("mrk,mrn->mkn", Jb, Jth))
        Uc = (Jth - np.einsum("mrk,mkn->mrn", Jb, coef)) / noise_px
        Uc *= colfree[:, None, :]
        U[a:b] = Uc
    return Factors(U, cols, seen)
