"""How the solver core's cost grows: CPU time and peak memory of one solve vs rig size and presses.

    .venv/bin/python -m bench scaling                     # 4-64 cameras x 250-8000 presses
    .venv/bin/python -m bench.bench_scaling --cameras 4 16 --presses 250 1000 4000

Not part of the default ``python -m bench`` run (``DEFAULT = False``): the full grid takes several
minutes. Each case runs in a fresh subprocess: a ceiling grid of n x n cameras (0.8 m apart,
2.7 m high, EUCM, the lab's 4-LED board at 0.45 m, 40 % tilted, 0.15 px noise, the synthetic
start of ``pixart_cli.testing.synthetic``), solved with ``SolveOptions(outlier_rejection=False,
compute_covariance=False)`` on one BLAS thread. Printed per case: points, board frames, iterations,
CPU seconds of ``solve`` (process time), CPU seconds per iteration, and the peak of memory
allocated during the solve (tracemalloc, numpy included; a second, untimed solve) and the
process' peak RSS. Then the growth exponent b of ``time ~ presses^b`` per rig size (least squares
on the logs, per iteration as well, since the iteration count varies), and of
``time/iteration ~ points^b`` over all cases. The normal equations are kept sparse: arrays grow
with the observations (views and pairs of views of a frame), none with frames x frames or
cameras^2 x frames, so b stays near 1.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

DEFAULT = False          # python -m bench runs this only when named
SIDES = {4: 2, 16: 4, 36: 6, 64: 8}
PRESSES = (250, 500, 1000, 2000, 4000, 8000)


def grid_problem(n_side: int, n_presses: int, seed: int = 0):
    """The synthetic ceiling grid with ``n_presses`` board frames, built with one projection per
    camera (``testing.synthetic.make_problem`` loops per press and camera, too slow for 64
    cameras x 8000 presses). Same geometry, model, noise and start perturbation."""
    from pixart_cli import cameras
    from pixart_cli.geometry import rotvec_to_matrix
    from pixart_cli.solver import CameraVar, Link, ObsBlock, PoseVar, Problem, SequenceVar
    from pixart_cli.testing.synthetic import IMAGE, LAB_BOARD, board_poses, lab_cameras

    rng = np.random.default_rng(seed)
    spacing = 0.8
    Tc = lab_cameras(n_side, spacing, 2.7, rng)
    C = len(Tc)
    mdl = cameras.get("eucm")
    values = []
    for _ in range(C):
        f = rng.uniform(1190, 1230)
        values.append(np.array([rng.uniform(0.5, 0.6), 1.05, f, f * rng.uniform(0.995, 1.005),
                                512 + rng.normal(0, 5), 384 + rng.normal(0, 5)]))
    fixed = np.zeros(6, dtype=bool)
    fixed[1] = True
    n_draw = int(n_presses * 1.3) + 20
    Tb = board_poses(n_draw, np.zeros(2), np.full(2, (n_side - 1) * spacing), 0.45, 0.4, rng)
    Xw = np.einsum("kij,pj->kpi", Tb[:, :3, :3], LAB_BOARD) + Tb[:, None, :3, 3]   # (K, 4, 3)
    nrm = Tb[:, :3, 2]
    per_cam = []
    counts = np.zeros(n_draw, dtype=np.int64)
    for c in range(C):
        T = Tc[c]
        Xc = (Xw.reshape(-1, 3) - T[:3, 3]) @ T[:3, :3]
        uv, ok = mdl.project(values[c], Xc)
        to_cam = T[:3, 3] - Xw.reshape(-1, 3)
        cosang = np.einsum("ni,ni->n", to_cam, np.repeat(nrm, 4, axis=0)) / np.linalg.norm(to_cam, axis=1)
        ok &= (Xc[:, 2] > 0.1) & (cosang > np.cos(0.8))
        ok &= (uv[:, 0] >= 0) & (uv[:, 0] <= IMAGE[0] - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= IMAGE[1] - 1)
        idx = np.flatnonzero(ok)
        per_cam.append((idx, uv[idx]))
        np.add.at(counts, idx // 4, 1)
    keep = np.flatnonzero(counts >= 4)[:n_presses]
    newk = np.full(n_draw, -1, dtype=np.int64)
    newk[keep] = np.arange(len(keep))
    blocks = []
    for c, (idx, uv) in enumerate(per_cam):
        k = newk[idx // 4]
        m = k >= 0
        if not m.any():
            continue
        point = (idx % 4)[m]
        blocks.append(ObsBlock(camera=c, chain=[Link("pose", c, False), Link("seq", 0, True)],
                               seq=0, frame=k[m], point=point, X=LAB_BOARD[point],
                               uv=uv[m] + rng.normal(0, 0.15, (int(m.sum()), 2)),
                               sigma=np.full(int(m.sum()), 0.15)))
    cams = []
    for c in range(C):
        v = values[c].copy()
        v[2:4] *= 1.0 + rng.normal(0, 0.02, 2)
        v[4:6] += rng.normal(0, 8.0, 2)
        v[0] = np.clip(v[0] + rng.normal(0, 0.03), 0.0, 1.0)
        cams.append(CameraVar(name=f"cam{c:02d}", model="eucm", values=v, fixed=fixed.copy()))
    poses = []
    for c in range(C):
        T = Tc[c].copy()
        if c > 0:
            T[:3, 3] += rng.normal(0, 0.05, 3)
            T[:3, :3] = rotvec_to_matrix(rng.normal(0, 0.035, 3)) @ T[:3, :3]
        poses.append(PoseVar(name=f"cam{c:02d}", T=T, constant=(c == 0)))
    Tb0 = Tb[keep].copy()
    K = len(Tb0)
    Tb0[:, :3, 3] += rng.normal(0, 0.02, (K, 3))
    Tb0[:, :3, :3] = rotvec_to_matrix(rng.normal(0, 0.035, (K, 3))) @ Tb0[:, :3, :3]
    return Problem(cameras=cams, poses=poses, sequences=[SequenceVar(name="board", T=Tb0)],
                   blocks=blocks)


def one(n_side: int, n_presses: int) -> dict:
    """Solve one case in this process (the subprocess side); returns the figures."""
    import copy
    import resource
    import tracemalloc

    from pixart_cli.solver import SolveOptions, solve

    prob = grid_problem(n_side, n_presses)
    opts = SolveOptions(outlier_rejection=False, compute_covariance=False)
    spare = copy.deepcopy(prob)
    c0 = time.process_time()
    sol = solve(prob, opts)
    cpu = time.process_time() - c0
    tracemalloc.start()
    solve(spare, opts)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {"cameras": n_side * n_side, "presses": len(prob.sequences[0].T),
            "points": int(sum(len(b.frame) for b in prob.blocks)), "iterations": sol.iterations,
            "status": sol.status, "cpu_s": cpu, "peak_mb": peak / 2**20, "rss_mb": rss}


def run_case(n_side: int, n_presses: int) -> dict:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1"}
    r = subprocess.run([sys.executable, "-m", "bench.bench_scaling", "--one", str(n_side),
                        str(n_presses)], capture_output=True, text=True, env=env, timeout=1800)
    if r.returncode != 0:
        raise RuntimeError(f"case {n_side}x{n_side}, {n_presses} presses failed: "
                           f"{r.stderr.strip()[-1000:]}")
    out: dict = json.loads(r.stdout.strip().splitlines()[-1])
    return out


def exponent(x: list[float], y: list[float]) -> float:
    """Least-squares slope of log y on log x (nan with fewer than 2 points)."""
    if len(x) < 2:
        return float("nan")
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m bench scaling")
    ap.add_argument("--cameras", type=int, nargs="+", default=sorted(SIDES), choices=sorted(SIDES))
    ap.add_argument("--presses", type=int, nargs="+", default=list(PRESSES))
    ap.add_argument("--one", type=int, nargs=2, metavar=("N_SIDE", "PRESSES"), help=argparse.SUPPRESS)
    args = ap.parse_args([] if argv is None else argv)
    if args.one:
        print(json.dumps(one(*args.one)))
        return
    print("solve time and memory vs rig size and presses (one subprocess per case, one BLAS "
          "thread, no rejection, no covariance)")
    print(f"{'cams':>4s} {'presses':>7s} {'points':>7s} {'iters':>5s} {'cpu s':>8s} "
          f"{'s/iter':>7s} {'peak MB':>8s} {'rss MB':>7s}  status", flush=True)
    rows = []
    for cams in args.cameras:
        for presses in args.presses:
            r = run_case(SIDES[cams], presses)
            rows.append(r)
            print(f"{r['cameras']:4d} {r['presses']:7d} {r['points']:7d} {r['iterations']:5d} "
                  f"{r['cpu_s']:8.2f} {r['cpu_s'] / max(r['iterations'], 1):7.3f} "
                  f"{r['peak_mb']:8.1f} {r['rss_mb']:7.1f}  {r['status']}", flush=True)
    print("growth exponents b (time ~ presses^b, least squares on logs):")
    for cams in args.cameras:
        rs = [r for r in rows if r["cameras"] == cams]
        b = exponent([r["presses"] for r in rs], [r["cpu_s"] for r in rs])
        bi = exponent([r["presses"] for r in rs], [r["cpu_s"] / max(r["iterations"], 1) for r in rs])
        bm = exponent([r["presses"] for r in rs], [r["peak_mb"] for r in rs])
        print(f"  {cams:2d} cameras: solve {b:.2f}, per iteration {bi:.2f}, peak memory {bm:.2f}")
    b_all = exponent([r["points"] for r in rows], [r["cpu_s"] / max(r["iterations"], 1) for r in rows])
    print(f"  all cases: time per iteration ~ points^{b_all:.2f}")


if __name__ == "__main__":
    main(sys.argv[1:])
