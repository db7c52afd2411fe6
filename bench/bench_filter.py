"""filter + merge on a long simulated 16-camera capture: wall time, peak memory, frames/s.

Default: 5 minutes of capture (~1 M frames); ``PIXART_BENCH_FILTER_MINUTES=60`` for the issue's hour
(~11.5 M frames, goal < 30 s and < 2 GB). The stages run in a child process so its peak RSS is
theirs alone. Baselines measured in the same run: the capture replay of the same data (the stage
before), and a naive per-frame Python loop (nearest track per point, plain mean per track) on the
first ``BASELINE_FRAMES`` frames (no sample reassembly, no robust statistics: a floor for
Python loops, not a correct filter); and reading the capture alone, the floor of any filter.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BASELINE_FRAMES = 300_000

_CHILD = r"""
import json, resource, sys, time
from pixart_cli.filter import stage as F
from pixart_cli.merge import stage as M
from pixart_cli.simulate import stage as simulate
rig = simulate.preset("ceiling16")
t, c = time.perf_counter(), time.process_time()
b = F.run(sys.argv[1], rig)
t_filter = time.perf_counter() - t
t = time.perf_counter()
s = M.run([b], rig)
t_merge = time.perf_counter() - t
cpu = time.process_time() - c
print(json.dumps({"cpu_s": cpu, "filter_s": t_filter, "merge_s": t_merge, "frames": b.frames,
                  "blinks": len(b.blinks), "presses": len(s.presses),
                  "observations": len(s.observations),
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def naive_filter(path: str, max_frames: int, gate_px: float = 6.0, rate_hz: float = 100.0) -> int:
    """A straightforward per-frame Python loop: nearest open track per point, mean per track.

    Returns the number of tracks of blink length found (frames read up to ``max_frames``)."""
    from pixart_cli.formats.capture import CaptureStatus, iter_capture

    open_tracks: dict[int, list[list[float]]] = {}  # camera -> tracks [t_last, x_sum, y_sum, n]
    done = 0
    frames = 0
    for chunk in iter_capture(path, CaptureStatus()):
        for i in range(len(chunk["t_s"])):
            cam = chunk["camera_id"][i]
            if cam is None:
                continue
            t = chunk["t_s"][i]
            tracks = open_tracks.setdefault(cam, [])
            for x, y in ((chunk["xa"][i], chunk["ya"][i]), (chunk["xb"][i], chunk["yb"][i])):
                if x is None:
                    continue
                best, best_d = None, gate_px
                for tr in tracks:
                    d = math.hypot(tr[1] / tr[3] - x, tr[2] / tr[3] - y)
                    if d < best_d:
                        best, best_d = tr, d
                if best is None:
                    tracks.append([t, x, y, 1])
                else:
                    best[0], best[1], best[2], best[3] = t, best[1] + x, best[2] + y, best[3] + 1
            keep = []
            for tr in tracks:
                if t - tr[0] > 3.5 / rate_hz:
                    done += 5 <= tr[3] <= 17
                else:
                    keep.append(tr)
            open_tracks[cam] = keep
            frames += 1
            if frames >= max_frames:
                return done
    return done


def _parse_only(path: str) -> int:
    from pixart_cli.formats.capture import CaptureStatus, iter_capture

    return sum(len(c["t_s"]) for c in iter_capture(path, CaptureStatus()))


def main() -> None:
    from pixart_cli.capture import stage as capture
    from pixart_cli.simulate import stage as simulate

    minutes = float(os.environ.get("PIXART_BENCH_FILTER_MINUTES", "5"))
    rig = simulate.preset("ceiling16")
    with tempfile.TemporaryDirectory(prefix="bench_filter_") as tmp:
        out = Path(tmp)
        t = time.perf_counter()
        simulate.run(rig, out, presses=0, seed=7, sun=True, duration_s=minutes * 60,
                     lost_rate=0.01, glitch_rate=0.005)
        t_sim = time.perf_counter() - t
        raw = str(out / "raw.json")
        t = time.perf_counter()
        trailer = capture.replay(str(out / "capture.log"), rig, raw)
        t_replay = time.perf_counter() - t
        size_mb = os.path.getsize(raw) / 1e6
        res = subprocess.run([sys.executable, "-c", _CHILD, raw], capture_output=True, text=True,
                             check=True)
        fig = json.loads(res.stdout.strip().splitlines()[-1])
        t = time.perf_counter()
        _parse_only(raw)
        t_parse = time.perf_counter() - t
        n_base = min(BASELINE_FRAMES, trailer.frames)
        t = time.perf_counter()
        naive_filter(raw, n_base)
        t_naive = time.perf_counter() - t
    frames = fig["frames"]
    total = fig["filter_s"] + fig["merge_s"]
    rate = frames / total
    naive_rate = n_base / t_naive
    print(f"capture: {minutes:g} min x 16 cameras, {frames} frames, {size_mb:.0f} MB "
          f"(simulated in {t_sim:.1f} s)")
    print(f"filter {fig['filter_s']:.2f} s + merge {fig['merge_s']:.3f} s = {total:.2f} s, "
          f"{rate / 1e3:.0f} k frames/s (CPU {fig['cpu_s']:.2f} s: "
          f"{frames / fig['cpu_s'] / 1e3:.0f} k frames/s), peak RSS {fig['peak_mb']:.0f} MB; "
          f"{fig['blinks']} blinks, {fig['presses']} presses, {fig['observations']} observations")
    print(f"baseline capture replay (same data): {t_replay:.2f} s, {frames / t_replay / 1e3:.0f} k "
          f"frames/s; filter+merge / replay time = {total / t_replay:.2f}")
    print(f"floor: reading the capture alone (iter_capture, orjson) {t_parse:.2f} s; filter+merge "
          f"beyond reading {max(total - t_parse, 0):.2f} s")
    print(f"baseline naive per-frame Python loop: {naive_rate / 1e3:.0f} k frames/s on {n_base} "
          f"frames; speed-up {rate / naive_rate:.1f}x")
    hour = 16 * 2 * 100 * 3600
    print(f"extrapolated to 1 h x 16 cameras ({hour / 1e6:.1f} M frames): {hour / rate:.1f} s "
          f"wall, {hour * fig['cpu_s'] / frames:.1f} s CPU (goal < 30 s), naive "
          f"{hour / naive_rate:.0f} s")
