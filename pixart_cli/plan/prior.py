"""The state of knowledge a plan starts from (docs/plan.md): the calibration's joint covariance
(``result.json`` ``extra.localisation``), or the rig's priors (pose guesses, intrinsic sigmas;
unknown intrinsics get a wide prior) plus, with ``--sets``, the information of the presses already
made (their board poses estimated from the pose guesses, their own point errors).
"""

from __future__ import annotations

import numpy as np

from pixart_cli import geometry
from pixart_cli.errors import InvalidInput
from pixart_cli.models.result import Result
from pixart_cli.models.rig import Rig
from pixart_cli.models.sets import Sets
from pixart_cli.plan import info
from pixart_cli.solver import locsigma as ls

DEFAULT_NOISE_PX = 0.15
WIDE = {"f": 100.0, "u": 60.0, "other": 0.3}   # 1-sigma of an intrinsic without a prior (px, px, unitless)


def wide(name: str) -> float:
    return WIDE["f"] if name in ("fu", "fv", "fx", "fy") else (
        WIDE["u"] if name in ("u0", "v0", "cx", "cy") else WIDE["other"])


def release_held(cams: list[ls.LocCamera], C: np.ndarray, rig: Rig) -> np.ndarray:
    """A parameter the solve held (zero variance) that the rig does not fix gets a wide prior: a
    later solve with more data frees it again (EUCM beta stays held: unobservable at these fields
    of view)."""
    from pixart_cli import cameras as registry

    fixed = {c.name: set(c.fixed or []) for c in rig.cameras}
    C = C.copy()
    k = 0
    for c in cams:
        for p in registry.info(c.model).params:
            if C[k, k] <= 0 and p not in fixed.get(c.name, set()) and not (c.model == "eucm" and p == "beta"):
                C[k, k] = wide(p) ** 2
            k += 1
        k += 6
    return C


def from_calib(calib: Result) -> tuple[list[ls.LocCamera], np.ndarray, float]:
    """(cameras, joint covariance, blink noise px) of a calibration."""
    loc = (calib.extra or {}).get("localisation")
    if not isinstance(loc, dict) or "covariance" not in loc:
        raise InvalidInput("calib: the result has no extra.localisation covariance (re-solve it "
                           "with this version of pixart solve)")
    by = {c.name: c for c in calib.cameras}
    cams = []
    for e in loc["cameras"]:
        c = by[e["name"]]
        cams.append(ls.LocCamera(c.name, c.model, np.asarray(c.values, dtype=float),
                                 np.asarray(c.T_ref_cam, dtype=float), c.image_width or 1024,
                                 c.image_height or 768))
    return cams, np.asarray(loc["covariance"], dtype=float), float(loc.get("noise_px") or DEFAULT_NOISE_PX)


def from_rig(rig: Rig) -> tuple[list[ls.LocCamera], np.ndarray]:
    """(cameras at their pose guesses, diagonal prior covariance)."""
    from pixart_cli import cameras as registry

    cams, var = [], []
    for c in rig.cameras:
        if c.pose_guess is None:
            raise InvalidInput(f"rig: camera {c.name} has no pose_guess; plan needs one per camera "
                               "(or give --calib)")
        params = registry.info(c.model).params
        sig = []
        for j, p in enumerate(params):
            s = c.values_sigma[j] if c.values_sigma is not None else None
            if p in (c.fixed or []) or (c.model == "eucm" and p == "beta"):
                s = 0.0
            if s is None:
                s = wide(p)
            sig.append(float(s))
        sig += list(c.pose_guess.sigma_m3()) + list(c.pose_guess.sigma_rad3())
        var += [s * s for s in sig]
        cams.append(ls.LocCamera(c.name, c.model, np.asarray(c.values, dtype=float),
                                 geometry.parse_transform(c.pose_guess.value), rig.image.width,
                                 rig.image.height))
    return cams, np.diag(var)


def _ippe(cam: ls.LocCamera, board: np.ndarray, uv: np.ndarray) -> list[np.ndarray]:
    """Both planar PnP poses T_ref_board of the board seen at pixels uv by ``cam``
    (:func:`pixart_cli.pnp.ippe`, the one the solve's initialisation uses)."""
    from pixart_cli import cameras as registry
    from pixart_cli import pnp

    d, ok = registry.get(cam.model).unproject(cam.values, uv)
    if len(uv) < 4 or not ok.all() or np.any(d[:, 2] <= 1e-6):
        return []
    T, err = pnp.ippe(board[None], (d[:, :2] / d[:, 2:3])[None])
    return [cam.T @ T[0, k] for k in range(2) if np.isfinite(err[0, k]) and np.all(np.isfinite(T[0, k]))]


def _floor_pose(hits: np.ndarray, board: np.ndarray, h: float) -> np.ndarray:
    """T_ref_board of a flat board at height h whose LEDs were localised at ``hits`` (L, 2)."""
    b = board[:, :2] - board[:, :2].mean(0)
    a = hits - hits.mean(0)
    th = np.arctan2(np.sum(b[:, 0] * a[:, 1] - b[:, 1] * a[:, 0]), np.sum(a * b))
    centre = np.r_[hits.mean(0), h]
    return info.board_pose(centre, th, np.zeros(2), board.mean(0))


def _reproj(cams: list[ls.LocCamera], obs: dict[int, np.ndarray], board: np.ndarray, T: np.ndarray) -> float:
    X = info.led_points(T[None], board).reshape(-1, 3)
    return float(sum(np.sum((ls.project(cams[i], X)[0] - uv) ** 2) for i, uv in obs.items()))


def sets_presses(rig: Rig, cams: list[ls.LocCamera], sets: Sets
                 ) -> tuple[info.Candidates, np.ndarray, float]:
    """The presses of ``sets`` as candidates (board poses estimated from the cameras' current
    poses: floor presses by their plane hits at the session's height, hand-held ones by planar PnP),
    which cameras saw them completely (M, C) and the median point error (px). Presses no camera saw
    completely are left out."""
    board = np.asarray(rig.board.points_m, dtype=float)
    base = rig.board.height_m if rig.board.height_m is not None else 0.45
    sess = {s.name: s for s in sets.sessions}
    name_i = {c.name: i for i, c in enumerate(cams)}
    id_i = {c.camera_id: name_i[c.name] for c in rig.cameras if c.name in name_i}
    by_press: dict[int, dict[int, np.ndarray]] = {}
    errs: list[float] = []
    for o in sets.observations:
        i = name_i.get(o.camera) if o.camera is not None else id_i.get(o.camera_id)
        if i is None or not o.complete or any(p is None for p in o.points) or len(o.points) != len(board):
            continue
        by_press.setdefault(o.press, {})[i] = np.asarray(o.points, dtype=float)
        errs += [float(e) for e in o.stderr_px if e is not None]
    mounts, Ts, seen = [], [], []
    for p in sets.presses:
        obs = by_press.get(p.press)
        if not obs:
            continue
        s = sess.get(p.session)
        if s is not None and s.mount == "floor":
            h = s.board_height_m if s.board_height_m is not None else base
            hits = np.concatenate([ls._plane(*ls.rays(cams[i].model, cams[i].values, cams[i].T, uv), h)
                                   for i, uv in obs.items()]).reshape(len(obs), len(board), 2).mean(0)
            T = _floor_pose(hits, board, h)
            mounts.append("floor")
        else:
            sols = [T for i, uv in obs.items() for T in _ippe(cams[i], board, uv)]
            if not sols:
                continue
            T = min(sols, key=lambda T: _reproj(cams, obs, board, T))
            mounts.append("free")
        Ts.append(T)
        row = np.zeros(len(cams), dtype=bool)
        row[list(obs)] = True
        seen.append(row)
    T = np.array(Ts).reshape(-1, 4, 4)
    centre = T[:, :3, :3] @ board.mean(0) + T[:, :3, 3] if len(T) else np.zeros((0, 3))
    yaw = np.arctan2(T[:, 1, 0], T[:, 0, 0]) if len(T) else np.zeros(0)
    cand = info.Candidates(np.array(mounts), centre, yaw, np.zeros((len(T), 2)), T)
    noise = float(np.median(errs)) if errs else DEFAULT_NOISE_PX
    return cand, np.array(seen).reshape(-1, len(cams)), noise


def add_sets(rig: Rig, cams: list[ls.LocCamera], C: np.ndarray, free: np.ndarray, sets: Sets,
             noise_px: float | None) -> tuple[np.ndarray, int, float]:
    """(covariance over the free parameters after the presses of ``sets``, presses used, their
    point noise px): the rig's prior information plus each press's (board pose marginalised)."""
    cand, seen, noise = sets_presses(rig, cams, sets)
    s = noise_px if noise_px is not None else noise
    if not len(cand.T):
        return C, 0, s
    board = np.asarray(rig.board.points_m, dtype=float)
    fac = info.factors(cams, board, cand, s, free, seen=seen)
    Info = np.linalg.inv(C)
    for m in range(len(cand.T)):
        cols = fac.cols[m]
        u = fac.U[m]
        np.add.at(Info, (cols[:, None], cols[None, :]), u.T @ u)
    Cn = np.linalg.inv(Info)
    return 0.5 * (Cn + Cn.T), len(cand.T), s
