"""Whole commands, as a user runs them, next to their anchors, in one run: ``python -m bench commands``.

Every stage of the README's session runs as a subprocess (``pixart STAGE ...``, start-up and
imports included), 3 times; the medians of CPU seconds (user + system of the child) and wall
seconds are printed with the peak memory, on two data sets:

* the sample: ``samples/capture.log.gz`` and ``samples/rig.json`` (4 cameras, 80 presses);
* a 16-camera night: ``pixart simulate --preset ceiling16 --duration-s D`` with D =
  ``PIXART_BENCH_COMMANDS_SECONDS`` (default 3600 s of capture: the hour issue 13 names, ~5 minutes
  for the whole run on 2 shared cores; 900 for a quarter hour in ~2.5; the length is printed).

Anchors, measured in the same run, ratio = pixart / anchor (CPU):

* capture: python-can's ``LogReader`` merely iterating the same log (a subprocess as well);
* solve's start-up alone: a process that imports what ``pixart solve`` imports and solves nothing
  (and the interpreter with numpy, pydantic, click and orjson alone), the floor a command / core
  ratio cannot go below (:func:`anchor_startup`);
* solve: on the command's own job, in-process CPU: the initialisation (``solve.init.starts``), all
  the LM solves the stage makes (EUCM: the held solve, its check, a re-solve when a hold is released;
  other models: probe, weak-direction holds, final) and the LM core alone (one
  ``solver.solve`` from the same start on the problem the result is the minimum of, its holds
  applied up front: the work a solve of this job cannot avoid);
  ``mrcal.optimize`` through bench/mrcal_driver.py on the lab's 4-point geometry (2x2 square board,
  bench_mrcal.lab_speed) with as many board poses as the job, and on mrcal's home ground, a 10x7
  chessboard seen by as many cameras (bench_mrcal.chessboard_problem, 50 poses);
  ``scipy.optimize.least_squares`` on the job's own problem, capped: trf with a finite-difference
  Jacobian given the sparsity pattern (bench_solve.run_scipy) and trf + lsmr given pixart's analytic
  sparse Jacobian (bench_solve.run_scipy_analytic).

    .venv/bin/python -m bench commands
    PIXART_BENCH_COMMANDS_SECONDS=900 .venv/bin/python -m bench commands

The solve row alone on given jobs (the whole command as a subprocess, start-up included, next to
the LM core on the same job, medians of 3):

    .venv/bin/python -m bench.bench_commands --solve samples/out/job.json [JOB ...]

Every stage with its anchors on nights of your own instead of the sample and the simulated hour: a
folder with ``rig.json`` and one capture log (``capture.log``, as ``pixart simulate --out DIR``
writes it, or any log ``pixart capture --from-log`` reads), each folder one data set:

    .venv/bin/pixart simulate --preset ceiling16 --duration-s 7200 --seed 5 --out /tmp/night5
    .venv/bin/python -m bench.bench_commands --night /tmp/night5 [DIR ...]

(a 16-camera job with 2,000 presses: ``pixart simulate --preset ceiling16 --presses 2000 --seed 1``,
then capture, filter, merge and job as in :func:`stages`.)
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = ROOT / "samples"
PIXART = Path(sys.executable).parent / "pixart"
ROUNDS = int(os.environ.get("PIXART_BENCH_COMMANDS_ROUNDS", "3"))
SECONDS_16 = float(os.environ.get("PIXART_BENCH_COMMANDS_SECONDS", "3600"))
SCIPY_NFEV = int(os.environ.get("PIXART_BENCH_COMMANDS_SCIPY_NFEV", "30"))

_WRAPPER = """
import resource, subprocess, sys, time
t0 = time.perf_counter()
p = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
wall = time.perf_counter() - t0
ru = resource.getrusage(resource.RUSAGE_CHILDREN)
sys.stderr.buffer.write(p.stderr[-2000:])
print(wall, ru.ru_utime + ru.ru_stime, ru.ru_maxrss, p.returncode)
"""


def run_timed(args: list[str], cwd: Path, ok: tuple[int, ...] = (0,)) -> tuple[float, float, int]:
    """One subprocess run: (wall s, CPU s, peak RSS MB). A small wrapper starts it, so its peak
    memory is its own and not this process's."""
    p = subprocess.run([sys.executable, "-c", _WRAPPER, *args], capture_output=True, text=True,
                       cwd=cwd, env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
    wall, cpu, rss, rc = p.stdout.split()
    if int(rc) not in ok:
        raise RuntimeError(f"{' '.join(args)}: exit {rc}: {p.stderr.strip()[-500:]}")
    return float(wall), float(cpu), int(rss) // 1024


def median_run(args: list[str], cwd: Path, ok: tuple[int, ...] = (0,)) -> dict[str, float]:
    runs = [run_timed(args, cwd, ok) for _ in range(ROUNDS)]
    return {"wall": statistics.median(r[0] for r in runs), "cpu": statistics.median(r[1] for r in runs),
            "mb": max(r[2] for r in runs)}


def pixart(*args: str) -> list[str]:
    return [str(PIXART), "-q", "--no-progress", *args]


# ------------------------------------------------------------------ the stages of one data set

def stages(work: Path, rig: Path, log: Path, nightly: bool) -> list[tuple[str, list[str], tuple[int, ...]]]:
    """The README's session on ``log``: (stage, command, exit codes that count as done)."""
    w = str(work)
    out = [
        ("capture", pixart("capture", "--rig", str(rig), "--from-log", str(log), "-o", f"{w}/raw.json"), (0,)),
        ("filter", pixart("filter", f"{w}/raw.json", "--rig", str(rig), "-o", f"{w}/blinks.json"), (0,)),
        ("merge", pixart("merge", f"{w}/blinks.json", "--rig", str(rig), "-o", f"{w}/sets.json"), (0,)),
        ("job", pixart("job", "--rig", str(rig), f"{w}/sets.json", "-o", f"{w}/job.json"), (0,)),
        ("solve", pixart("solve", f"{w}/job.json", "-o", f"{w}/result.json"), (0, 4)),
        ("export", pixart("export", f"{w}/result.json", "-f", "all", "-o", f"{w}/calib"), (0,)),
        ("report", pixart("report", f"{w}/result.json", "--sets", f"{w}/sets.json", "-o",
                          f"{w}/report.html"), (0,)),
        ("localize", pixart("localize", f"{w}/blinks.json", "--calib", f"{w}/result.json",
                            "--height-m", "0.45", "-o", f"{w}/points.json"), (0,)),
        ("validate", pixart("validate", f"{w}/result.json"), (0,)),
    ]
    if nightly:
        out.append(("nightly", pixart("nightly", "--config", f"{w}/night/nightly.json"), (0, 4)))
    return out


def _nightly_store(work: Path, rig: Path, log: Path) -> None:
    """A nightly configuration on the sample: the rig, one log in logs/, the sample's gates."""
    night = work / "night"
    (night / "logs").mkdir(parents=True, exist_ok=True)
    shutil.copy(rig, night / "rig.json")
    shutil.copy(log, night / "logs" / log.name)
    cfg = json.loads((SAMPLES / "nightly.json").read_text())
    cfg.pop("notify", None)
    (night / "nightly.json").write_text(json.dumps(cfg))


def _fresh_nightly(work: Path) -> None:
    """Each nightly run starts from an empty store (else the second run is a stale night)."""
    cfg = json.loads((work / "night" / "nightly.json").read_text())
    shutil.rmtree(work / "night" / str(cfg.get("output", "calibrations")), ignore_errors=True)


def time_stages(work: Path, rig: Path, log: Path, nightly: bool) -> dict[str, dict[str, float]]:
    times: dict[str, dict[str, float]] = {}
    if nightly:
        _nightly_store(work, rig, log)
    for name, cmd, ok in stages(work, rig, log, nightly):
        if name in ("export", "report", "localize", "validate") and not (work / "result.json").exists():
            print(f"    {name:9s} skipped: solve wrote no result", flush=True)
            continue
        runs = []
        for _ in range(ROUNDS):
            if name == "nightly":
                _fresh_nightly(work)
            if name == "export":
                shutil.rmtree(work / "calib", ignore_errors=True)
            runs.append(run_timed(cmd, ROOT, ok))
        times[name] = {"wall": statistics.median(r[0] for r in runs),
                       "cpu": statistics.median(r[1] for r in runs), "mb": max(r[2] for r in runs)}
        print(f"    {name:9s} {times[name]['cpu']:7.2f} s CPU  {times[name]['wall']:7.2f} s wall  "
              f"{times[name]['mb']:5d} MB", flush=True)
    return times


# ------------------------------------------------------------------ anchors

def anchor_logreader(log: Path) -> dict[str, float]:
    """python-can's LogReader iterating the log, as a subprocess (its start-up included)."""
    code = ("import can, sys; n = sum(1 for _ in can.LogReader(sys.argv[1])); "
            "print(n, file=sys.stderr)")
    return median_run([sys.executable, "-c", code, str(log)], ROOT)


THIRD_PARTY = "import numpy, pydantic, click, orjson"
# what `pixart solve` imports before it reads the job, under the CLI's collector policy as the
# command imports it (pixart_cli.heap.gc_policy)
SOLVE_IMPORTS = ("import pixart_cli.cli\nfrom pixart_cli.heap import gc_policy\nwith gc_policy():\n"
                 "    import pixart_cli.commands.solve, pixart_cli.solve.stage")


@functools.cache   # the same processes for every data set of a run: measured once
def anchor_startup() -> dict[str, float]:
    """CPU seconds of a process that only starts: the interpreter with the third-party packages the
    solve command imports (numpy, pydantic, click, orjson), and with everything it imports
    (pixart's modules and models too), nothing solved (medians of ROUNDS, one BLAS thread): the
    floor of a whole command, which a command / core ratio cannot go below."""
    return {"third_party": median_run([sys.executable, "-c", THIRD_PARTY], ROOT)["cpu"],
            "solve": median_run([sys.executable, "-c", SOLVE_IMPORTS], ROOT)["cpu"]}


def startup_line(up: dict[str, float], core: float) -> str:
    """The start-up figures next to a core: its seconds and the command / core floor they make."""
    return (f"start-up alone {up['solve']:.2f} s CPU (of which the interpreter with numpy, pydantic, "
            f"click and orjson {up['third_party']:.2f} s): command / core cannot go below "
            f"x{(up['solve'] + core) / core:.2f}")


def anchor_core(job_path: Path) -> dict[str, Any]:
    """In-process CPU seconds (medians) on the command's own job: the initialisation
    (``solve.init.starts``, the start tried first), every LM solve the stage makes (held solve
    and check, or probe and weak-direction holds, final: ``solve.handle.solve_handled``) and the LM core alone: one
    ``solver.solve`` with the stage's options from the same start on the problem the result is the
    minimum of (the holds the stage ends with applied up front, so the core does not crawl along
    the alpha-beta valleys the holds avoid), to the same final cost. Also the problem of
    the best start, for scipy."""
    import copy

    import numpy as np

    from pixart_cli.solve import handle
    from pixart_cli.solve.build import build_problem
    from pixart_cli.solve.init import starts
    from pixart_cli.solve.jobio import parse
    from pixart_cli.solver import solve

    job = json.loads(job_path.read_text())
    init_t: list[float] = []
    all_t: list[float] = []
    core_t: list[float] = []
    info: dict[str, Any] = {}
    problem = None
    inner = handle.solve
    for _ in range(ROUNDS):
        pj = parse(job, job_path.parent, "job")
        values = [c.values.copy() for c in pj.cams]
        fixed = [c.fixed.copy() for c in pj.cams]
        c0 = time.process_time()
        _, poses, seq_T = starts(pj, values)[0]
        init_t.append(time.process_time() - c0)
        problem, _ = build_problem(pj, values, fixed, poses, seq_T)
        keep = copy.deepcopy(problem)
        core_p = copy.deepcopy(problem)
        calls: list[tuple[float, int]] = []

        def timed(prob: Any, opts: Any, _calls: list[tuple[float, int]] = calls) -> Any:
            t0 = time.process_time()
            sol = inner(prob, opts)
            _calls.append((time.process_time() - t0, sol.iterations))
            return sol

        handle.solve = timed   # type: ignore[assignment]
        try:
            sol, _, _ = handle.solve_handled(problem, None)
        finally:
            handle.solve = inner   # type: ignore[assignment]
        all_t.append(sum(t for t, _ in calls))
        for cam, done in zip(core_p.cameras, sol.problem.cameras, strict=True):
            held = np.asarray(done.fixed, dtype=bool)
            cam.fixed = held.copy()
            cam.values = np.where(held, done.values, cam.values)   # held values (alpha*beta kept)
        c0 = time.process_time()
        core = solve(core_p, handle.default_options())
        core_t.append(time.process_time() - c0)
        info = {"solves": len(calls), "iterations": [it for _, it in calls],
                "core_iterations": core.iterations,
                "core_cost_rel": abs(core.final_cost - sol.final_cost) / max(abs(sol.final_cost), 1e-300)}
        problem = keep
    n_frames = sum(len(s.T) for s in problem.sequences) if problem is not None else 0
    return {"init": statistics.median(init_t), "lm_all": statistics.median(all_t),
            "core": statistics.median(core_t), "frames": n_frames, "problem": problem, **info}


def anchor_mrcal(n_side: int, n_presses: int) -> dict[str, Any] | None:
    """mrcal.optimize and pixart's core on the lab's 4-point geometry of the same size
    (bench_mrcal.lab_speed: CPU, medians of interleaved rounds)."""
    from bench import bench_mrcal

    why = bench_mrcal.mrcal_unavailable()
    if why is not None:
        print(f"    mrcal: not run ({why})")
        return None
    return bench_mrcal.lab_speed(n_side, n_presses, "pinhole", rounds=ROUNDS)


def anchor_mrcal_chessboard(n_cameras: int) -> dict[str, Any] | None:
    """mrcal.optimize and pixart's core on mrcal's home ground: a 10 x 7 chessboard seen by as many
    cameras side by side (bench_mrcal.chessboard_problem, 50 board poses, radtan), where the
    per-pose work is amortised over 70 corners."""
    from bench import bench_mrcal

    if bench_mrcal.mrcal_unavailable() is not None:
        return None
    return bench_mrcal.speed(bench_mrcal.chessboard_problem(n_cameras, 50), rounds=ROUNDS)


def anchor_scipy(problem: Any) -> dict[str, Any]:
    """scipy least_squares on the job's own problem, capped at SCIPY_NFEV evaluations: trf with the
    FD Jacobian and its sparsity (bench_solve.run_scipy), then with pixart's analytic Jacobian
    (bench_solve.run_scipy_analytic, trf + lsmr)."""
    import copy

    from bench import bench_solve

    c0 = time.process_time()
    res, _ = bench_solve.run_scipy(copy.deepcopy(problem), SCIPY_NFEV)
    out = {"cpu": time.process_time() - c0, "nfev": int(res.nfev), "cost": float(res.cost),
           "status": int(res.status)}
    c0 = time.process_time()
    res, _ = bench_solve.run_scipy_analytic(copy.deepcopy(problem), SCIPY_NFEV)
    out.update(jac_cpu=time.process_time() - c0, jac_nfev=int(res.nfev), jac_status=int(res.status))
    return out


# ------------------------------------------------------------------ one data set

def bench_set(title: str, work: Path, rig: Path, log: Path, n_side: int, nightly: bool,
              simulate: dict[str, float] | None = None) -> None:
    print(f"== {title}", flush=True)
    print(f"  commands (subprocess, -q, medians of {ROUNDS}):", flush=True)
    t = time_stages(work, rig, log, nightly)
    if simulate is not None:
        t = {"simulate": simulate, **t}
    print("  anchors:", flush=True)
    lr = anchor_logreader(log)
    if not (work / "result.json").exists():
        print(f"    capture: python-can LogReader {lr['cpu']:.2f} s CPU; solve: no result, no solve anchors")
        return
    print(f"    python-can LogReader iterating the log: {lr['cpu']:.2f} s CPU", flush=True)
    core = anchor_core(work / "job.json")
    print(f"    solve ({core['frames']} board poses): initialisation {core['init']:.2f} s CPU "
          f"(= {core['init'] / core['core'] * core['core_iterations']:.1f} of the core's iterations at its "
          f"mean {1000 * core['core'] / core['core_iterations']:.0f} ms); "
          f"{core['solves']} LM solves (held + check, or probe + holds; final) {core['lm_all']:.2f} s, iterations "
          f"{core['iterations']}; LM core alone (one solve from the start, final holds up front) "
          f"{core['core']:.2f} s, {core['core_iterations']} iterations, same cost to "
          f"{core['core_cost_rel']:.0e}", flush=True)
    up = anchor_startup()
    print(f"    {startup_line(up, core['core'])}", flush=True)
    mr = anchor_mrcal(n_side, core["frames"])
    mc = anchor_mrcal_chessboard(n_side * n_side)
    if mc is not None:
        print(f"    mrcal on a 10x7 chessboard ({mc['cameras']} cameras, {mc['frames']} poses, "
              f"{mc['points']} points): {mc['mrcal_cpu']:.2f} s CPU, pixart's core "
              f"{mc['ours_cpu']:.2f} s: x{mc['ours_cpu'] / mc['mrcal_cpu']:.2f}", flush=True)
    sp = anchor_scipy(core["problem"])
    print(f"    scipy least_squares FD: {sp['cpu']:.2f} s CPU, {sp['nfev']} evaluations "
          f"(cap {SCIPY_NFEV}, status {sp['status']}); with pixart's analytic Jacobian (trf, lsmr): "
          f"{sp['jac_cpu']:.2f} s, {sp['jac_nfev']} evaluations (status {sp['jac_status']})", flush=True)
    print(f"  {'stage':9s} {'CPU s':>7s} {'wall s':>7s} {'MB':>5s}  anchor (CPU s, ratio = pixart / anchor)")
    for name, r in t.items():
        line = f"  {name:9s} {r['cpu']:7.2f} {r['wall']:7.2f} {int(r['mb']):5d}  "
        if name == "capture":
            line += f"python-can LogReader {lr['cpu']:.2f} s: x{r['cpu'] / lr['cpu']:.2f}"
        elif name == "solve":
            line += (f"LM core {core['core']:.2f} s: x{r['cpu'] / core['core']:.2f}; all {core['solves']} LM "
                     f"solves {core['lm_all']:.2f} s: x{r['cpu'] / core['lm_all']:.2f}; init {core['init']:.2f} s; "
                     f"scipy FD ({sp['nfev']} evals) {sp['cpu']:.2f} s: x{r['cpu'] / sp['cpu']:.2f}; "
                     f"scipy analytic Jacobian ({sp['jac_nfev']} evals) {sp['jac_cpu']:.2f} s: "
                     f"x{r['cpu'] / sp['jac_cpu']:.2f}")
            if mr is not None:
                line += (f"; mrcal ({mr['cameras']} cams, {mr['frames']} poses, 2x2 board) "
                         f"{mr['mrcal_cpu']:.2f} s: x{r['cpu'] / mr['mrcal_cpu']:.2f} "
                         f"(pixart core there {mr['ours_cpu']:.2f} s: x{mr['ours_cpu'] / mr['mrcal_cpu']:.2f})")
        print(line, flush=True)


def night_files(folder: Path) -> tuple[Path, Path]:
    """(rig, capture log) of a night folder: its ``rig.json`` and its one capture log
    (``capture.log`` or ``capture.log.gz`` first, else the one file ``pixart capture --from-log``
    reads as a log: pixart_cli.capture.logs.detect_format). SystemExit naming the folder when
    either is missing or the log is not the only one."""
    from pixart_cli.capture.logs import detect_format
    from pixart_cli.errors import PixartError

    rig = folder / "rig.json"
    if not rig.is_file():
        raise SystemExit(f"{folder}: no rig.json (a night folder holds rig.json and one capture log)")
    for name in ("capture.log", "capture.log.gz"):
        if (folder / name).is_file():
            return rig, folder / name

    def is_log(f: Path) -> bool:
        try:
            detect_format(str(f), None)
        except PixartError:
            return False
        return True

    logs = sorted(f for f in folder.iterdir() if f.is_file() and f != rig and is_log(f))
    if len(logs) != 1:
        raise SystemExit(f"{folder}: expected one capture log, found {len(logs)}"
                         f"{': ' + ', '.join(f.name for f in logs) if logs else ''}")
    return rig, logs[0]


def nights(folders: list[str]) -> None:
    """Every stage with its anchors on each night folder (:func:`night_files`); the mrcal anchor
    on a square grid of as many cameras as the rig has (rounded up)."""
    import math

    with tempfile.TemporaryDirectory(prefix="bench_commands.") as tmp:
        for k, folder in enumerate(folders):
            rig, log = night_files(Path(folder).resolve())
            n_cams = len(json.loads(rig.read_text()).get("cameras", []))
            truth = rig.parent / "truth.json"
            presses = len(json.loads(truth.read_text()).get("presses", [])) if truth.is_file() else None
            work = Path(tmp) / f"night{k}"
            work.mkdir()
            bench_set(f"{folder}: {n_cams} cameras, {log.name}"
                      + (f", {presses} presses" if presses is not None else ""),
                      work, rig, log, max(1, math.ceil(math.sqrt(n_cams))), nightly=False)


def main() -> None:
    with tempfile.TemporaryDirectory(prefix="bench_commands.") as tmp:
        work = Path(tmp) / "sample"
        work.mkdir()
        bench_set("sample: 4 cameras, 80 presses (samples/capture.log.gz)", work,
                  SAMPLES / "rig.json", SAMPLES / "capture.log.gz", 2, nightly=True)
        work16 = Path(tmp) / "grid16"
        sim = median_run(pixart("simulate", "--preset", "ceiling16", "--duration-s", f"{SECONDS_16:g}",
                                "--seed", "1", "--out", str(work16 / "sim")), ROOT)
        truth = json.loads((work16 / "sim" / "truth.json").read_text())
        n_presses = len(truth.get("presses", []))
        bench_set(f"16-camera grid, {SECONDS_16:g} s of capture ({SECONDS_16 / 3600:.2f} h, {n_presses} "
                  f"presses; PIXART_BENCH_COMMANDS_SECONDS sets the length)", work16,
                  work16 / "sim" / "rig.json", work16 / "sim" / "capture.log", 4, nightly=False,
                  simulate=sim)


def solve_rows(jobs: list[str]) -> None:
    """The solve row on existing jobs: the command (subprocess, CPU and wall, medians of ROUNDS)
    and in-process the initialisation, all the stage's LM solves and the LM core alone."""
    up = anchor_startup()
    with tempfile.TemporaryDirectory(prefix="bench_solve_rows.") as tmp:
        for job in jobs:
            jp = Path(job).resolve()
            cmd = median_run(pixart("solve", str(jp), "-o", f"{tmp}/result.json"), ROOT, ok=(0, 4))
            core = anchor_core(jp)
            print(f"{job}: {core['frames']} board poses", flush=True)
            print(f"  pixart solve (whole command) {cmd['cpu']:6.2f} s CPU {cmd['wall']:6.2f} s wall "
                  f"{int(cmd['mb']):5d} MB", flush=True)
            print(f"  LM core alone                {core['core']:6.2f} s CPU ({core['core_iterations']} "
                  f"iterations, same final cost to {core['core_cost_rel']:.0e}): command / core "
                  f"x{cmd['cpu'] / core['core']:.2f}", flush=True)
            print(f"  {startup_line(up, core['core'])}", flush=True)
            print(f"  of which in the command: initialisation {core['init']:.2f} s (= "
                  f"{core['init'] / core['core'] * core['core_iterations']:.1f} of the core's iterations at its "
                  f"mean {1000 * core['core'] / core['core_iterations']:.0f} ms), "
                  f"{core['solves']} LM "
                  f"solves {core['lm_all']:.2f} s (iterations {core['iterations']})", flush=True)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--solve"] and sys.argv[2:]:
        solve_rows(sys.argv[2:])
    elif sys.argv[1:2] == ["--night"] and sys.argv[2:]:
        nights(sys.argv[2:])
    elif sys.argv[1:]:
        raise SystemExit("usage: python -m bench.bench_commands [--solve JOB [JOB ...] | --night DIR [DIR ...]]")
    else:
        main()
