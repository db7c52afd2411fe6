"""The reference frame moved onto marked floor points (the job's ``floor_marks``, docs/plan.md).

The solve anchors x, y and yaw of a floor frame only by the camera pose priors (guesses). Marked
presses (the board centre put on known floor points ``m_j``) define them instead: after the solve,
the x, y, yaw motion ``G`` that best maps the solved board centres ``c_j`` of the marked presses onto
``m_j`` (least squares weighted by the marks' placement sigmas) is applied to every camera and board
pose, and the covariance of the global parameters is carried into that frame (a gauge fix):

    e'_g = (I - Gam M Jc A) e_g - Gam M Jc n_b + Gam M e_m

``e_g`` the error of the global parameters (intrinsics, camera poses; covariance ``C`` of the solve),
``e_b = A e_g + n_b`` that of the marked board poses (``A = -Hbb^-1 Hbg`` from their own
observations, ``n_b`` of covariance ``s2 Hbb^-1`` independent of ``e_g``: the exact block inverse
of the information matrix), ``Jc`` board pose -> board centre, ``M = (B^T W B)^-1 B^T W`` the fit of
the x, y, yaw motion ``B`` of the centres, ``Gam`` that motion on the camera poses, ``e_m`` the
placement errors (``sigma_m`` per axis). A whole-frame motion of the solution is removed exactly
(``A Gam = Gam_b``), so what is left is relative to the marks: the prior guesses' hold on the
frame no longer counts, the marks' precision and the board centres' own error do.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from pixart_cli import cameras, geometry
from pixart_cli.errors import UnsupportedInput
from pixart_cli.models.result import Warning_
from pixart_cli.solve.build import Mapping
from pixart_cli.solve.jobio import ParsedJob
from pixart_cli.solve.specs import MarkSpec
from pixart_cli.solver import Solution
from pixart_cli.solver.robust import weight

log = logging.getLogger(__name__)

COMPONENTS = ("tx", "ty", "tz", "rx", "ry", "rz")
RESIDUAL_WARN_SIGMA = 4.0   # a mark this far off the others (in its own sigma) is named in a warning


def _skew(v: np.ndarray) -> np.ndarray:
    """(N, 3, 3) cross-product matrices of v (N, 3)."""
    S = np.zeros((len(v), 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    S[:, 1, 0], S[:, 2, 0], S[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return S


def _fit2(c: np.ndarray, m: np.ndarray, w: np.ndarray) -> np.ndarray:
    """4x4 x, y, yaw motion G minimising sum w |G c - m|^2 (c, m (K, 2))."""
    wn = w / w.sum()
    cc, cm = wn @ c, wn @ m
    a, b = c - cc, m - cm
    th = float(np.arctan2(np.sum(wn * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])), np.sum(wn[:, None] * a * b)))
    R = geometry.rot_z(th)
    G = np.eye(4)
    G[:3, :3] = R
    G[:2, 3] = cm - R[:2, :2] @ cc
    return G


def _press_jacobians(pj: ParsedJob, sol: Solution, s: int, k: int, col: dict[str, int], F: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(Hbb (d, d), Hbg (d, F)) of board frame ``k`` of problem sequence ``s`` from its own used
    observations (whitened, the final IRLS weights), in the solver's perturbation conventions."""
    problem = sol.problem
    seq = problem.sequences[s]
    planar = seq.planar_z is not None
    d = 3 if planar else 6
    Tb = seq.T[k]
    Hbb, Hbg = np.zeros((d, d)), np.zeros((d, F))
    for b, blk in enumerate(problem.blocks):
        if blk.seq != s:
            continue
        rows = (blk.frame == k) & sol.valid[b] & ~sol.outlier[b]
        if not rows.any():
            continue
        head = [ln for ln in blk.chain if ln.kind == "pose"]
        if len(head) != 1 or head[0].direct or blk.chain[-1].kind != "seq" or not blk.chain[-1].direct:
            raise UnsupportedInput("floor_marks: a marked press is seen through a chain other than "
                                   "[T_ref_cam inverse, board sequence] (a job of pixart job)")
        pose = problem.poses[head[0].index]
        cam = problem.cameras[blk.camera]
        model = cameras.get(cam.model)
        Rc, tc = pose.T[:3, :3], pose.T[:3, 3]
        Xb = blk.X[rows] @ Tb[:3, :3].T            # board point offsets in the reference frame
        Xr = Xb + Tb[:3, 3]
        Xc = (Xr - tc) @ Rc                        # R_c^T (X_ref - t_c)
        _, _, JX, Jp = model.project_jacobian(cam.values, Xc)
        sig = np.asarray(blk.sigma, dtype=float)[rows]
        r = sol.residuals[b][rows] / sig[:, None]
        w = weight(problem.loss, np.einsum("mi,mi->m", r, r), problem.loss_scale)
        JXr = JX @ Rc.T                            # d uv / d X_ref (N, 2, 3)
        if planar:
            dXb = np.zeros((len(Xr), 3, 3))
            dXb[:, 0, 0] = dXb[:, 1, 1] = 1.0
            dXb[:, 0, 2], dXb[:, 1, 2] = -Xb[:, 1], Xb[:, 0]
        else:
            dXb = np.concatenate([np.broadcast_to(np.eye(3), (len(Xr), 3, 3)), -_skew(Xb)], axis=2)
        Jb = JXr @ dXb
        q = Xr - tc
        Jpose = np.concatenate([-JX @ Rc.T, JX @ Rc.T @ _skew(q)], axis=2)   # [dt, dr] of T_ref_cam
        Jg = np.zeros((len(Xr), 2, F))
        free = np.flatnonzero(~np.asarray(cam.fixed, dtype=bool))
        params = cameras.info(cam.model).params
        for j in free:
            c = col.get(f"{cam.name}.{params[j]}")
            if c is not None:
                Jg[:, :, c] = Jp[:, :, j]
        if not pose.constant:
            for a, comp in enumerate(COMPONENTS):
                Jg[:, :, col[f"pose:{pose.name}.{comp}"]] = Jpose[:, :, a]
        sw = (np.sqrt(w) / sig)[:, None, None]
        Jb, Jg = (Jb * sw).reshape(-1, d), (Jg * sw).reshape(-1, F)
        Hbb += Jb.T @ Jb
        Hbg += Jb.T @ Jg
    return Hbb, Hbg


def _frame_rotation(names: list[str], R: np.ndarray) -> np.ndarray:
    """(F, F) map of the global parameter errors under a rotation R of the reference frame
    (intrinsics unchanged; each pose's dt and dr rotated)."""
    F = len(names)
    Q = np.eye(F)
    for i, n in enumerate(names):
        if n.startswith("pose:") and n.endswith(".tx"):
            Q[i:i + 3, i:i + 3] = R
        if n.startswith("pose:") and n.endswith(".rx"):
            Q[i:i + 3, i:i + 3] = R
    return Q


def _gauge(names: list[str], problem: Any) -> np.ndarray:
    """(F, 3) how the global parameters move under a small x, y, yaw motion of the whole frame
    about its origin."""
    Gam = np.zeros((len(names), 3))
    T = {p.name: p.T for p in problem.poses}
    for i, n in enumerate(names):
        if n.startswith("pose:") and n.endswith(".tx"):
            t = T[n[5:-3]][:3, 3]
            Gam[i, 0], Gam[i + 1, 1] = 1.0, 1.0
            Gam[i, 2], Gam[i + 1, 2] = -t[1], t[0]
            Gam[i + 5, 2] = 1.0
    return Gam


def fix_frame(pj: ParsedJob, sol: Solution, mp: Mapping) -> dict[str, Any] | None:
    """Move the solution (in place: problem poses and sequences, ``sol.covariance``) onto the job's
    marked floor points; ``sol.extra["floor_marks"]`` says how (None when the job has no marks or
    fewer than two marked presses were solved; a warning is logged then)."""
    if not pj.marks:
        return None
    problem = sol.problem
    used: list[tuple[MarkSpec, int]] = []
    notes: list[dict[str, Any]] = []
    for m in pj.marks:
        s = mp.seq.get(m.seq)
        ok = s is not None and m.index < len(problem.sequences[s].T) and any(
            blk.seq == s and np.any((blk.frame == m.index) & sol.valid[b] & ~sol.outlier[b])
            for b, blk in enumerate(problem.blocks))
        if s is None or not ok:
            log.warning("floor mark on %s[%d]: the press was not solved (no used observation); "
                        "left out", m.seq, m.index)
            notes.append({"code": "floor_mark_unused", "message": f"the marked press {m.seq}[{m.index}] "
                          "was not solved (no used observation): its mark is left out",
                          "advice": "mark a press that cameras saw whole"})
            continue
        used.append((m, s))
    if len(used) < 2:
        log.warning("fewer than two marked presses were solved: x, y and yaw stay anchored by the "
                    "camera pose priors")
        notes.append({"code": "floor_marks_too_few", "message": "fewer than two marked presses were "
                      "solved: x, y and yaw stay anchored by the camera pose priors",
                      "advice": "mark two or more presses that cameras saw"})
        sol.extra["floor_marks"] = {"used": 0, "marks": [], "warnings": notes}
        return None
    if any(p.constant for p in problem.poses):
        raise UnsupportedInput("floor_marks: a camera pose is held constant (no pose guesses in the rig); "
                               "marks need the frame anchored by pose guesses")
    c0 = np.array([(problem.sequences[s].T[m.index] @ np.r_[m.point, 1.0])[:2] for m, s in used])
    mk = np.array([m.xy for m, _ in used])
    wm = np.array([1.0 / m.sigma_m ** 2 for m, _ in used])
    G = _fit2(c0, mk, wm)
    for p in problem.poses:
        p.T = G @ p.T
    for sq in problem.sequences:
        sq.T = np.einsum("ij,kjl->kil", G, sq.T)
    names = list(sol.param_names)
    F = len(names)
    col = {n: i for i, n in enumerate(names)}
    C = np.asarray(sol.covariance, dtype=float)
    bad = ~np.all(np.isfinite(C), axis=1) if C.size else np.zeros(0, dtype=bool)
    Q = _frame_rotation(names, G[:3, :3])
    C0 = np.where(np.isfinite(C), C, 0.0)
    Cr = Q @ C0 @ Q.T
    s2 = float(sol.sigma2) if np.isfinite(sol.sigma2) and sol.sigma2 > 0 else 1.0
    A_rows, N_blocks, Jc_blocks, c1 = [], [], [], []
    for m, s in used:
        Hbb, Hbg = _press_jacobians(pj, sol, s, m.index, col, F)
        Hinv = np.linalg.pinv(Hbb)
        A_rows.append(-Hinv @ Hbg)
        N_blocks.append(s2 * Hinv)
        Tb = problem.sequences[s].T[m.index]
        v = Tb[:3, :3] @ m.point
        c1.append((v + Tb[:3, 3])[:2])
        if problem.sequences[s].planar_z is not None:
            Jc_blocks.append(np.array([[1.0, 0.0, -v[1]], [0.0, 1.0, v[0]]]))
        else:
            Jc_blocks.append(np.c_[np.eye(2, 3), -_skew(v[None])[0][:2]])
    A = np.vstack(A_rows)
    D = A.shape[0]
    K = len(used)
    N = np.zeros((D, D))
    Jc = np.zeros((2 * K, D))
    o = 0
    for j, (Nj, Jj) in enumerate(zip(N_blocks, Jc_blocks, strict=True)):
        d = len(Nj)
        N[o:o + d, o:o + d] = Nj
        Jc[2 * j:2 * j + 2, o:o + d] = Jj
        o += d
    c1a = np.array(c1)
    B = np.zeros((2 * K, 3))
    B[0::2, 0] = B[1::2, 1] = 1.0
    B[0::2, 2], B[1::2, 2] = -c1a[:, 1], c1a[:, 0]
    W = np.repeat(wm, 2)
    M = np.linalg.solve((B.T * W) @ B, B.T * W)        # (3, 2K)
    Sm = np.diag(1.0 / W)
    Gam = _gauge(names, problem)
    T = np.eye(F) - Gam @ M @ Jc @ A
    Cn = T @ Cr @ T.T + Gam @ M @ (Jc @ N @ Jc.T + Sm) @ M.T @ Gam.T
    Cn = 0.5 * (Cn + Cn.T)
    if C.size:
        Cn[bad, :] = np.nan
        Cn[:, bad] = np.nan
    sol.covariance = Cn
    # each mark's misfit after the fit, against its predicted spread (the gauge part cancels)
    Cb = N + A @ Cr @ A.T
    Ires = np.eye(2 * K) - B @ M
    Cres = Ires @ (Jc @ Cb @ Jc.T + Sm) @ Ires.T
    res = (c1a - mk).ravel()
    rows = []
    for j, (m, _) in enumerate(used):
        r = float(np.hypot(*res[2 * j:2 * j + 2]))
        sr = float(np.sqrt(max(np.trace(Cres[2 * j:2 * j + 2, 2 * j:2 * j + 2]), 0.0)))
        rows.append({"sequence": m.seq, "index": m.index, "x_m": float(m.xy[0]), "y_m": float(m.xy[1]),
                     "sigma_m": m.sigma_m, "residual_mm": round(1000 * r, 3),
                     "residual_sigma_mm": round(1000 * sr, 3)})
        if sr > 0 and r > RESIDUAL_WARN_SIGMA * sr:
            log.warning("floor mark on %s[%d] is %.1f mm off the other marks (%.1f sigma): a wrong press "
                        "or a mis-measured mark?", m.seq, m.index, 1000 * r, r / sr)
            notes.append({"code": "floor_mark_misfit", "message": f"the marked press {m.seq}[{m.index}] "
                          f"sits {1000 * r:.1f} mm off its mark after the fit ({r / sr:.1f} sigma)",
                          "advice": "check the press index or time and the mark's coordinates"})
    th = float(np.arctan2(G[1, 0], G[0, 0]))
    info = {"used": K, "moved": {"x_m": round(float(G[0, 3]), 6), "y_m": round(float(G[1, 3]), 6),
                                 "yaw_rad": round(th, 6)}, "marks": rows, "warnings": notes}
    sol.extra["floor_marks"] = info
    log.info("frame moved onto %d marked floor points by x %.4f m, y %.4f m, yaw %.5f rad", K,
             G[0, 3], G[1, 3], th)
    return info


def result_warnings(sol: Solution) -> list[Warning_]:
    """result.json warnings of the marks (unused, too few, misfit) that :func:`fix_frame` noted."""
    return [Warning_(**w) for w in (sol.extra.get("floor_marks") or {}).get("warnings", [])]
