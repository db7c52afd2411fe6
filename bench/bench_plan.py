"""Is `pixart plan` worth following? Presses needed to reach a target p95 localisation error,
following the plan vs random driving vs a regular grid (issue 14).

A simulated lab (the simulator's truth cameras for a seed, its LED visibility model, 0.1 px point
noise) starts from a robot session of BASE random flat presses at 0.45 m. Then K more presses are
added, chosen (a) by `pixart plan` from the baseline's result.json, (b) at random (uniform x, y, yaw
over the floor; the same share of hand-held presses as the plan, tilted 0.5 rad about a random
board axis at a random height of the plan's, floor presses at the plan's board heights in the
plan's proportions), (c) on a regular grid of the floor with the same mix.
Each set is solved by the default pipeline (job mixing floor and hand sessions, solve) and scored:
true LED projections over the floor at 0.15, 0.45 and 0.9 m localised by each camera, aligned to the
truth in x, y and yaw only, p95 of the errors (worst height). The plan's own prediction is printed
beside it.

    python -m bench plan    # BENCH_PLAN_PRESET=ceiling4 BENCH_PLAN_SEEDS=1,2 BENCH_PLAN_K=5,10,20,40
                            # BENCH_PLAN_K_MORE=80,160 (random, grid only) BENCH_PLAN_TARGET_MM=3,5
    BENCH_PLAN_PRESET=ceiling16 BENCH_PLAN_SEEDS=1 python -m bench plan   # the 16-camera grid

Each seed line prints the plan's wall time and peak traced memory (tracemalloc) and the ratio
measured / predicted p95 after k planned presses (the plan's own prediction check).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from pixart_cli import io
from pixart_cli.job import stage as job
from pixart_cli.models.plan import Plan
from pixart_cli.models.result import Result
from pixart_cli.models.rig import Rig
from pixart_cli.models.sets import Observation, Press, Session, Sets
from pixart_cli.plan import info
from pixart_cli.plan import stage as plan
from pixart_cli.simulate import stage as simulate
from pixart_cli.simulate.options import SimOptions
from pixart_cli.simulate.scene import led_view, true_cameras
from pixart_cli.solve import stage as solve
from pixart_cli.solver import locsigma as ls

HEIGHTS = [0.15, 0.45, 0.9]
BASE = 30
NOISE_PX = 0.1


def lab(seed: int, preset: str = "ceiling4") -> tuple[Rig, list]:
    rig = simulate.preset(preset)
    rig.board.height_m = 0.45
    rig.board.heights_m = [0.45, 0.9]
    opts = SimOptions(seed=seed)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5117]).spawn(4)[0])
    return rig, true_cameras(rig, opts, rng)


def observe(rig: Rig, truth: list, poses: list[tuple[str, np.ndarray]], rng: np.random.Generator
            ) -> Sets:
    """Sets of the presses (mount, T_ref_board), sessions 'robot' (floor) and 'hand' (free)."""
    board = np.asarray(rig.board.points_m)
    opts = SimOptions()
    presses, obs = [], []
    for k, (mount, T) in enumerate(poses):
        uv, vis, _, _ = led_view(T, truth, board, rig.image.width, rig.image.height, opts)
        cams = []
        for ci, cam in enumerate(truth):
            if vis[ci].all():
                pts = uv[ci] + rng.normal(0, NOISE_PX, size=uv[ci].shape)
                obs.append(Observation(press=k, camera_id=cam.camera_id, camera=cam.name,
                                       points=pts.tolist(), stderr_px=[NOISE_PX] * len(board), complete=True))
                cams.append(cam.camera_id)
        presses.append(Press(press=k, session="robot" if mount == "floor" else "hand",
                             t_start_s=float(k), cameras=cams))
    return Sets(schema_version="pixart.sets/1", presses=presses, observations=obs,
                sessions=[Session(name="robot", mount="floor", board_height_m=0.45),
                          Session(name="hand", mount="free")])


def solve_sets(rig: Rig, sets: Sets, poses: list[tuple[str, np.ndarray]]) -> Result:
    # floor presses at another height than 0.45 need their own session
    heights = sorted({round(float(T[2, 3]), 3) for m, T in poses if m == "floor"})
    if len(heights) > 1:
        sess = [Session(name=f"robot{h:g}", mount="floor", board_height_m=h) for h in heights]
        for p, (m, T) in zip(sets.presses, poses, strict=True):
            if m == "floor":
                p.session = f"robot{round(float(T[2, 3]), 3):g}"
        sets.sessions = sess + [Session(name="hand", mount="free")]
    with tempfile.TemporaryDirectory() as d:
        j, files = job.build(rig, sets, data_name="job_data.json")
        for name, content in files.items():
            io.write_json(Path(d) / name, content)
        return solve.run(j, Path(d))


def _hits(res: Result, truth: list, h: float, step_m: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Where each estimated camera localises the true LEDs of a floor grid at height h (its plane
    hit), and the true x, y: ((N, 2), (N, 2)) pooled over the cameras."""
    est = [ls.LocCamera(c.name, c.model, np.asarray(c.values), np.asarray(c.T_ref_cam), c.image_width or 1024,
                        c.image_height or 768) for c in res.cameras]
    tru = {t.name: t for t in truth}
    grid = ls.floor_grid(est, h, step_m)
    hits, ref = [], []
    for e in est:
        t = tru[e.name]
        tc = ls.LocCamera(t.name, t.model, t.values, t.T_ref_cam, e.width, e.height)
        uv, ok = ls.project(tc, grid)
        ok &= ls.project(e, grid)[1]
        if ok.any():
            hits.append(ls._plane(*ls.rays(e.model, e.values, e.T, uv[ok]), h))
            ref.append(grid[ok, :2])
    return np.concatenate(hits), np.concatenate(ref)


def _align2(H: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The x, y, yaw motion (Rm (2, 2), ca, cb) best taking points H onto R: R ~ Rm (H - ca) + cb."""
    ca, cb = H.mean(0), R.mean(0)
    A, B = H - ca, R - cb
    th = np.arctan2(np.sum(A[:, 0] * B[:, 1] - A[:, 1] * B[:, 0]), np.sum(A * B))
    return np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]), ca, cb


def to_truth(res: Result, truth: list, heights: list[float] | None = None) -> np.ndarray:
    """The x, y, yaw motion (4, 4) taking the calibration's floor frame onto the lab's, as a robot
    driven by what the cameras localise sees it: the best alignment of the cameras' localisations
    of floor points at the board heights onto the truth (a fit of the camera poses instead is off
    by the cameras' height / focal trade-off: plan presses landed 20 cm away from where planned)."""
    hs = heights or [0.45, 0.9]
    pairs = [_hits(res, truth, h, 0.1) for h in hs]
    Rm, ca, cb = _align2(np.concatenate([p[0] for p in pairs]), np.concatenate([p[1] for p in pairs]))
    G = np.eye(4)
    G[:2, :2] = Rm
    G[:2, 3] = cb - Rm @ ca
    return G


def true_p95(res: Result, truth: list) -> float:
    worst = 0.0
    for h in HEIGHTS:
        H, R = _hits(res, truth, h)
        Rm, ca, cb = _align2(H, R)
        err = 1000 * np.linalg.norm((H - ca) @ Rm.T + cb - R, axis=1)
        worst = max(worst, float(np.percentile(err, 95)))
    return worst


def random_floor(rig: Rig, truth: list, n: int, rng: np.random.Generator, h: float = 0.45,
                 min_cams: int = 1) -> list[tuple[str, np.ndarray]]:
    """n random flat presses at height h, each fully seen by at least ``min_cams`` cameras."""
    cams = [ls.LocCamera(t.name, t.model, t.values, t.T_ref_cam, rig.image.width, rig.image.height) for t in truth]
    board = np.asarray(rig.board.points_m)
    xy = np.array([t.T_ref_cam[:2, 3] for t in truth])
    lo, hi = xy.min(0) - 0.3, xy.max(0) + 0.3
    out: list[tuple[str, np.ndarray]] = []
    while len(out) < n:
        T = info.board_pose(np.r_[rng.uniform(lo, hi), h], rng.uniform(-np.pi, np.pi), np.zeros(2), board.mean(0))
        if sum(bool(info.visible(c, T[None], board)[0]) for c in cams) >= min_cams:
            out.append(("floor", T))
    return out


def mixed(rig: Rig, truth: list, n: int, free_share: float, free_heights: list[float], rng: np.random.Generator,
          grid: bool, floor_heights: list[float]) -> list[tuple[str, np.ndarray]]:
    """n presses: floor (random or on a grid) and hand-held tilted ones in the plan's share, floor
    presses at the plan's board heights in the plan's proportions (``floor_heights`` one per press)."""
    board = np.asarray(rig.board.points_m)
    cams = [ls.LocCamera(t.name, t.model, t.values, t.T_ref_cam, rig.image.width, rig.image.height) for t in truth]
    xy = np.array([t.T_ref_cam[:2, 3] for t in truth])
    lo, hi = xy.min(0) - 0.3, xy.max(0) + 0.3
    n_free = int(round(free_share * n))
    kinds = ["free"] * n_free + ["floor"] * (n - n_free)
    rng.shuffle(kinds)
    side = int(np.ceil(np.sqrt(max(n, 1))))
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], side), np.linspace(lo[1], hi[1], side))
    spots = np.c_[gx.ravel(), gy.ravel()]
    out: list[tuple[str, np.ndarray]] = []
    k = 0
    tries = 0
    while len(out) < n and tries < 100 * n:
        tries += 1
        kind = kinds[len(out)]
        p = spots[k % len(spots)] if grid else rng.uniform(lo, hi)
        k += 1
        yaw = (np.pi / 2) * (k % 2) if grid else rng.uniform(-np.pi, np.pi)
        if kind == "floor":
            fh = floor_heights[(k if grid else int(rng.integers(0, len(floor_heights)))) % len(floor_heights)]
            T = info.board_pose(np.r_[p, fh], yaw, np.zeros(2), board.mean(0))
        else:
            axis = rng.integers(0, 2) if not grid else k % 2
            tilt = np.zeros(2)
            tilt[axis] = 0.5 * (1 if (rng.random() < 0.5 if not grid else (k // 2) % 2) else -1)
            h = free_heights[rng.integers(0, len(free_heights))] if not grid else free_heights[k % len(free_heights)]
            T = info.board_pose(np.r_[p, h], yaw, tilt, board.mean(0))
        if any(info.visible(c, T[None], board)[0] for c in cams):
            out.append((kind, T))
    return out


def base_presses(rig: Rig) -> int:
    """Baseline flat presses: BASE on the 4-camera ring, 8 per camera on larger rigs (plus half as
    many again seen by two cameras or more, so the grid's baseline is one connected calibration)."""
    return BASE if len(rig.cameras) <= 4 else 8 * len(rig.cameras)


def plan_lab(seed: int, n: int, preset: str = "ceiling4"
             ) -> tuple[Rig, list, list, Result, Plan, list, dict[str, float]]:
    """A lab for ``seed``: (rig, truth, baseline poses, baseline result, plan of ``n`` presses from
    it, the plan's presses placed in the lab, the plan's wall time s and peak traced memory MB)."""
    import tracemalloc

    rig, truth = lab(seed, preset)
    rng = np.random.default_rng(seed + 100)
    base = random_floor(rig, truth, base_presses(rig), rng)
    if len(rig.cameras) > 4:   # a grid's baseline needs overlaps to be one connected calibration
        base += random_floor(rig, truth, base_presses(rig) // 2, rng, min_cams=2)
    res0 = solve_sets(rig, observe(rig, truth, base, np.random.default_rng(seed + 200)), base)
    tracemalloc.start()
    t0 = time.perf_counter()
    pl, _ = plan.run(rig, res0, heights_m=HEIGHTS, n=n, noise_px=NOISE_PX)
    stats = {"time_s": time.perf_counter() - t0, "peak_mb": tracemalloc.get_traced_memory()[1] / 1e6}
    tracemalloc.stop()
    board = np.asarray(rig.board.points_m)
    G = to_truth(res0, truth)   # the plan is in the calibration's frame: place it in the lab's
    planned = [(p.mount, G @ info.board_pose(np.array([p.x_m, p.y_m, p.height_m]), p.yaw_rad,
                                             np.array(p.tilt_rad), board.mean(0))) for p in pl.presses]
    return rig, truth, base, res0, pl, planned, stats


def prediction(seed: int, ks: list[int]) -> list[tuple[int, float, float]]:
    """[(k, measured p95 mm, the plan's predicted p95 mm)] after following the first k presses of
    a plan made from the baseline calibration (the plan's own prediction check)."""
    rig, truth, base, _, pl, planned, _ = plan_lab(seed, max(ks))
    out = []
    for k in ks:
        poses = base + planned[:k]
        r = solve_sets(rig, observe(rig, truth, poses, np.random.default_rng(seed + 200)), poses)
        out.append((k, true_p95(r, truth), float(pl.presses[k - 1].after_mm or np.nan)))
    return out


def main() -> None:
    preset = os.environ.get("BENCH_PLAN_PRESET", "ceiling4")
    seeds = [int(s) for s in os.environ.get("BENCH_PLAN_SEEDS", "1,2").split(",")]
    ks = [int(k) for k in os.environ.get("BENCH_PLAN_K", "5,10,20,40").split(",")]
    more = [int(k) for k in os.environ.get("BENCH_PLAN_K_MORE", "80,160").split(",") if k]
    goals = [float(v) for v in os.environ.get("BENCH_PLAN_TARGET_MM", "3,5").split(",")]
    kall = ks + [k for k in more if k > max(ks)]
    rows: dict[str, dict[int, list[float]]] = {s: {k: [] for k in [0] + kall} for s in ("plan", "random", "grid")}
    pred: dict[int, list[float]] = {k: [] for k in [0] + ks}
    t0 = time.perf_counter()
    for seed in seeds:
        rig, truth, base, res0, pl, planned, st = plan_lab(seed, max(ks), preset)
        rng = np.random.default_rng(seed + 100)
        random_floor(rig, truth, base_presses(rig), rng)   # the baseline's draws again, so rng continues as before
        if len(rig.cameras) > 4:
            random_floor(rig, truth, base_presses(rig) // 2, rng, min_cams=2)
        p0 = true_p95(res0, truth)
        share = sum(p.mount == "free" for p in pl.presses) / len(pl.presses)
        fh = sorted({p.height_m for p in pl.presses if p.mount == "free"}) or [0.45]
        flh = [p.height_m for p in pl.presses if p.mount == "floor"] or [0.45]
        rnd = mixed(rig, truth, max(kall), share, fh, rng, grid=False, floor_heights=flh)
        grd = mixed(rig, truth, max(kall), share, fh, rng, grid=True, floor_heights=flh)
        for s in rows:
            rows[s][0].append(p0)
        pred[0].append(pl.predicted.before_mm or float("nan"))
        for k in kall:
            runs = (("plan", planned), ("random", rnd), ("grid", grd)) if k in ks else (("random", rnd), ("grid", grd))
            if k in ks:
                pred[k].append(pl.presses[k - 1].after_mm or float("nan"))
            for name, extra in runs:
                poses = base + extra[:k]
                r = solve_sets(rig, observe(rig, truth, poses, np.random.default_rng(seed + 200)), poses)
                rows[name][k].append(true_p95(r, truth))
        ratio = ", ".join(f"{k}: {rows['plan'][k][-1] / pred[k][-1]:.2f}" for k in ks)
        print(f"seed {seed}: {preset}, baseline {len(base)} flat presses; plan -n {max(ks)} in {st['time_s']:.1f} s, "
              f"peak {st['peak_mb']:.0f} MB traced; {100 * share:.0f} % hand-held, floor at "
              f"{', '.join(f'{h:g} m x{flh.count(h)}' for h in sorted(set(flh)))}; measured / predicted "
              f"p95 after k planned presses {ratio}; after {max(ks)}: measured {rows['plan'][max(ks)][-1]:.2f} mm, "
              f"one calibration's p95 predicted within {pl.extra['after_error_p95_band_mm']} mm (5/50/95 %); "
              f"{time.perf_counter() - t0:.0f} s", flush=True)
    print(f"p95 single-camera localisation error, worst of {HEIGHTS} m, mean over seeds {seeds} "
          f"({preset}, baseline random floor presses at 0.45 m):")
    print("  added   plan (predicted)   random    grid")
    for k in [0] + kall:
        pv = (f"{np.mean(rows['plan'][k]):6.2f} ({np.mean(pred[k]):6.2f})" if k in pred else " " * 15)
        print(f"  {k:5d}   {pv}   {np.mean(rows['random'][k]):6.2f}  {np.mean(rows['grid'][k]):6.2f}  mm")

    def needed(name: str, goal: float) -> float:
        for k in [0] + kall:
            if rows[name][k] and np.mean(rows[name][k]) <= goal:
                return float(k)
        return float("inf")

    for goal in goals:
        n_plan, n_rand, n_grid = needed("plan", goal), needed("random", goal), needed("grid", goal)

        def ratio_of(n_other: float, n_plan: float = n_plan) -> str:
            if not (0 < n_plan < float("inf")):
                return "n/a"
            return f">{max(kall) / n_plan:.2g}x" if n_other == float("inf") else f"{n_other / n_plan:.2g}x"

        print(f"presses to reach p95 <= {goal:g} mm: plan {n_plan:g}, random {n_rand:g}, grid {n_grid:g} "
              f"(of {[0] + kall}); random / plan {ratio_of(n_rand)}, grid / plan {ratio_of(n_grid)}")
