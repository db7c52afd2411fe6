"""Benchmarks of ``pixart track`` (``python -m bench track``).

1. Live: a simulated driving run of the 16-camera grid with 3 robots (BENCH_TRACK_LIVE_S seconds,
   default 20) played through the fake slcan adaptor at its bus rate (3,200 frames/s, the full
   16-camera frame rate), tracked by ``pixart track --interface slcan`` in a subprocess: latency
   from a frame's arrival (its host receive time) to its pose line being written, p50 and p99
   (the command prints them with -v), CPU used by the tracker, frames the adaptor had to drop.
   Baseline in the same run: ``pixart capture`` recording the same adaptor (its CPU).
2. Replay: the same grid and robots for BENCH_TRACK_MINUTES minutes (default 60: an hour, 11.5 M
   frames; simulated once into bench/out/), ``pixart track --from-log``: wall and CPU time, and
   frames/s. Baseline in the same run: ``pixart capture --from-log`` of the same log.

The load average is printed before and after (the machine is shared: latency tails grow with it).
"""

from __future__ import annotations

import os
import re
import resource
import subprocess
import sys
import time
from pathlib import Path

OUT = Path(__file__).parent / "out" / "track"
PIXART = Path(sys.executable).parent / "pixart"
LIVE_S = float(os.environ.get("BENCH_TRACK_LIVE_S", "20"))
MINUTES = float(os.environ.get("BENCH_TRACK_MINUTES", "60"))
PARTS = os.environ.get("BENCH_PARTS", "live,replay").split(",")
PRESET = os.environ.get("BENCH_TRACK_PRESET", "ceiling16")
"""ceiling16 (the full 16-camera frame rate, 3,200 frames/s) or ceiling4 (800 frames/s)."""


def _load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def simulate(folder: Path, seconds: float, seed: int = 1, preset: str = "ceiling16") -> Path:
    """A driving run (no board) of ``preset`` with 3 robots, and the true calibration beside it."""
    log = folder / "capture.log"
    if not log.exists():
        folder.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        subprocess.run([str(PIXART), "-q", "simulate", "--preset", preset, "--out", str(folder),
                        "--presses", "0", "--robots", "3", "--duration-s", str(seconds), "--seed",
                        str(seed)], check=True)
        print(f"  simulated {seconds:.0f} s in {time.perf_counter() - t0:.1f} s", flush=True)
    calib = folder / "calib.json"
    if not calib.exists():
        from pixart_cli import io
        from pixart_cli.models.truth import Truth
        from tests.test_track_sim import true_calib

        io.write_model(calib, true_calib(io.read_model(folder / "truth.json", Truth)))
    return folder


def _child_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _timed(cmd: list[str]) -> tuple[float, float, str]:
    """Run ``cmd``; wall s, CPU s of the child, its stderr."""
    c0, t0 = _child_cpu(), time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return time.perf_counter() - t0, _child_cpu() - c0, res.stderr


def live() -> None:
    from pixart_cli.capture.stage import log_blocks
    from pixart_cli.testing.fake_slcan import FakeSlcan, slcan_line

    folder = simulate(OUT / f"live{LIVE_S:.0f}{'' if PRESET == 'ceiling16' else PRESET}", LIVE_S + 2,
                      preset=PRESET)
    lines: list[bytes] = []
    n_t: list[float] = []
    for block in log_blocks(str(folder / "capture.log")):
        lines.extend(slcan_line(int(c), bytes(d)) for c, d in zip(block.can_id.tolist(), block.data, strict=True))
        n_t.extend((block.t_s[0], block.t_s[-1]))
    rate = len(lines) / (n_t[-1] - n_t[0])
    print(f"  live: {len(lines):,} frames at {rate:,.0f} frames/s through the fake slcan adaptor", flush=True)
    for name, cmd in (("track", ["-v", "track", "--rig", str(folder / "rig.json"), "--calib",
                                 str(folder / "calib.json"), "-o", str(OUT / "live_tracks.jsonl")]),
                      ("capture", ["capture", "--rig", str(folder / "rig.json"), "-o",
                                   str(OUT / "live_capture.jsonl")])):
        with FakeSlcan(rate_hz=rate, lines=lines) as dev:
            full = [str(PIXART), *cmd, "--interface", "slcan", "--channel", dev.port, "--duration", str(LIVE_S)]
            wall, cpu, err = _timed(full)
            dropped, sent = dev.dropped, dev.sent
        lat = re.search(r"latency p50 ([\d.]+) ms, p99 ([\d.]+) ms", err)
        extra = f", latency p50 {lat.group(1)} ms, p99 {lat.group(2)} ms" if lat else ""
        per_read = re.search(r"CPU per read p50 ([\d.]+) ms, p99 ([\d.]+) ms", err)
        if per_read:
            extra += f", tracking CPU per read p50 {per_read.group(1)} ms, p99 {per_read.group(2)} ms"
        print(f"  live {name}: CPU {cpu:.2f} s over {wall:.1f} s ({100 * cpu / wall:.0f} % of a core), "
              f"adaptor sent {sent:,}, dropped {dropped:,}{extra}", flush=True)
        summary = [ln for ln in err.splitlines() if ln.startswith(f"{name}:")]
        if summary:
            print(f"    {summary[-1]}", flush=True)


def replay() -> None:
    folder = simulate(OUT / f"replay{MINUTES:.0f}min", MINUTES * 60)
    log = folder / "capture.log"
    frames = sum(1 for _ in open(log, "rb"))
    print(f"  replay: {MINUTES:.0f} min of 16 cameras and 3 robots, {frames:,} frames", flush=True)
    cap_wall, cap_cpu, _ = _timed([str(PIXART), "-q", "capture", "--rig", str(folder / "rig.json"),
                                   "--from-log", str(log), "-o", str(OUT / "replay_capture.jsonl")])
    wall, cpu, err = _timed([str(PIXART), "track", "--rig", str(folder / "rig.json"), "--calib",
                             str(folder / "calib.json"), "--from-log", str(log), "-o",
                             str(OUT / "replay_tracks.jsonl")])
    print(f"  replay track: {wall:.1f} s wall, {cpu:.1f} s CPU, {frames / wall:,.0f} frames/s "
          f"({MINUTES * 60 / wall:.1f}x real time); capture of the same log: {cap_wall:.1f} s "
          f"(track/capture {wall / cap_wall:.1f}x)", flush=True)
    print(f"    {err.strip().splitlines()[-1]}", flush=True)


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    print(f"  {_load()}", flush=True)
    if "live" in PARTS:
        live()
    if "replay" in PARTS:
        replay()
    print(f"  {_load()}", flush=True)


if __name__ == "__main__":
    main()
