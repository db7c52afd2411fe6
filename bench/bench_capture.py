"""Benchmarks of ``pixart capture`` (``python -m bench capture``).

1. Replay of a candump -L log (default 1,000,000 frames, BENCH_REPLAY_FRAMES) to the capture file:
   the whole command in a subprocess (start-up, parse, decode, JSON written and fsynced), and the
   library call alone, against python-can's ``LogReader`` merely iterating the same file.
2. Live: the fake slcan adaptor on a pty offering 9,000 frames/s (a saturated 1 Mbit/s bus) for
   BENCH_LIVE_S seconds (default 20; set e.g. BENCH_LIVE_S=5 for a quick run): frames the adaptor had
   to drop and CPU used by the capture process, our chunked reader against python-can's slcan.
3. Peak memory (ru_maxrss of the capture subprocess) replaying two log sizes (BENCH_MEM_FRAMES,
   default 500,000 and 2,000,000; a 1-hour 16-camera capture is 11,520,000 frames).

Every figure is the median of BENCH_RUNS runs (default 5 for the replay, 3 for memory; the live
runs once per reader), with the load average printed before and after (the machine is shared).
BENCH_PARTS picks the parts (default ``replay,live,memory``). Logs are generated (vectorised) under
bench/out/.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

OUT = Path(__file__).parent / "out"
PIXART = Path(sys.executable).parent / "pixart"
RUNS = int(os.environ.get("BENCH_RUNS", "0")) or None
"""Runs per figure (None: 5 for the replay, 3 for memory)."""


def _load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def make_log(path: Path, n: int, seed: int = 0, piece: int = 1_000_000) -> Path:
    """A candump -L log of ``n`` frames: 16 cameras x 2 ids round robin, realistic absent slots
    (written in pieces of ``piece`` frames, so a 1-hour log does not need gigabytes of memory)."""
    if path.exists() and path.stat().st_size == n * 48:
        return path
    rng = np.random.default_rng(seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    t0 = 1_700_000_000_000_000
    with open(path, "wb") as fh:
        for start in range(0, n, piece):
            m = min(piece, n - start)
            micros = t0 + np.cumsum(rng.integers(100, 200, m))
            t0 = int(micros[-1])
            fh.write(_log_lines(rng, micros, start))
    return path


def _log_lines(rng: np.random.Generator, micros: np.ndarray, first: int) -> bytes:
    n = len(micros)
    ids = 0x64 + ((first + np.arange(n)) % 32)
    pts = rng.integers(0, 1024, (n, 4))
    pts[rng.random(n) < 0.7, 3] = 1023
    pts[rng.random(n) < 0.5, 1] = 1023
    data = np.zeros((n, 8), np.uint8)
    data[:, 0::2] = pts >> 8
    data[:, 1::2] = pts & 255
    hexch = np.frombuffer(b"0123456789ABCDEF", np.uint8)
    out = np.empty((n, 48), np.uint8)
    sec, us = micros // 1_000_000, micros % 1_000_000

    def digits(v: np.ndarray, w: int) -> np.ndarray:
        return (np.stack([(v // 10 ** (w - 1 - i)) % 10 for i in range(w)], 1) + 48).astype(np.uint8)

    out[:, 0] = ord("(")
    out[:, 1:11] = digits(sec, 10)
    out[:, 11] = ord(".")
    out[:, 12:18] = digits(us, 6)
    out[:, 18:27] = np.frombuffer(b") slcan0 ", np.uint8)
    out[:, 27], out[:, 28], out[:, 29] = hexch[ids >> 8], hexch[(ids >> 4) & 15], hexch[ids & 15]
    out[:, 30] = ord("#")
    out[:, 31:47:2] = hexch[data >> 4]
    out[:, 32:47:2] = hexch[data & 15]
    out[:, 47] = 10
    return out.tobytes()


_WRAPPER = """
import os, subprocess, sys, time
t0 = time.perf_counter()
rc = subprocess.call(sys.argv[1:], stdout=subprocess.DEVNULL)
wall = time.perf_counter() - t0
ru = __import__("resource").getrusage(__import__("resource").RUSAGE_CHILDREN)
print(wall, ru.ru_utime + ru.ru_stime, ru.ru_maxrss, rc)
"""


def _run(args: list[str]) -> tuple[float, float, int, int]:
    """Run a command; (wall s, CPU s, peak RSS kB, exit code). A small Python wrapper starts it,
    because a child forked from this (large) process would report this process's RSS as its peak."""
    out = subprocess.run([sys.executable, "-c", _WRAPPER, *args], capture_output=True, text=True,
                         check=True).stdout.split()
    return float(out[0]), float(out[1]), int(out[2]), int(out[3])


def bench_replay() -> None:
    import can

    from pixart_cli.capture.stage import replay

    n = int(os.environ.get("BENCH_REPLAY_FRAMES", "1000000"))
    log = make_log(OUT / f"replay_{n}.log", n)
    out = OUT / "replay.json"
    runs = RUNS or 5
    cmd, lib, base = [], [], []
    print(f"replay: {_load()} before")
    for _ in range(runs):
        wall, _, _, rc = _run([str(PIXART), "-q", "capture", "--from-log", str(log), "-o", str(out)])
        assert rc == 0, "pixart capture failed"
        cmd.append(wall)
        t0 = time.perf_counter()
        replay(str(log), None, str(out))
        lib.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        count = sum(1 for _ in can.LogReader(str(log)))
        base.append(time.perf_counter() - t0)
        assert count == n
    c, li, b = statistics.median(cmd), statistics.median(lib), statistics.median(base)
    size = out.stat().st_size / 1e6
    print(f"replay {n:,} frames ({log.stat().st_size / 1e6:.0f} MB log -> {size:.0f} MB capture), "
          f"median of {runs} ({_load()} after):")
    print(f"  pixart capture (whole command)   {c:6.2f} s  {n / c / 1e6:5.2f} M frames/s  "
          f"x{b / c:4.1f} vs LogReader")
    print(f"  capture.stage.replay (library)  {li:6.2f} s  {n / li / 1e6:5.2f} M frames/s  "
          f"x{b / li:4.1f} vs LogReader")
    print(f"  python-can LogReader, iterating  {b:6.2f} s  {n / b / 1e6:5.2f} M frames/s  (baseline)")


def bench_live() -> None:
    from pixart_cli.formats.capture import CaptureStatus, iter_capture
    from pixart_cli.testing.fake_slcan import FakeSlcan

    seconds = float(os.environ.get("BENCH_LIVE_S", "20"))
    rate = 9000.0
    total = int(rate * seconds)
    print(f"live: fake slcan adaptor offering {rate:,.0f} frames/s for {seconds:g} s "
          f"({total:,} frames; BENCH_LIVE_S sets the time)")
    results = {}
    for reader in ("chunked", "python-can"):
        out = OUT / f"live_{reader}.json"
        with FakeSlcan(rate_hz=rate, total=total) as fake:
            wall, cpu, _, rc = _run([str(PIXART), "-q", "capture", "--interface", "slcan",
                                     "--channel", fake.port, "--bitrate", "1000000",
                                     "--slcan-reader", reader, "--duration", str(seconds + 1),
                                     "-o", str(out)])
            sent, dropped, stall = fake.sent, fake.dropped, fake.max_stall_s
        status = CaptureStatus()
        for _ in iter_capture(out, status):
            pass
        results[reader] = (dropped, status.frames, sent, cpu, wall)
        print(f"  {reader:10s}  dropped by the adaptor {dropped:7,d} ({100 * dropped / total:5.1f} %)  "
              f"stored {status.frames:7,d} of {sent:7,d} sent  CPU {cpu:5.1f} s "
              f"({1e6 * cpu / max(status.frames, 1):5.1f} us/frame; {wall:.1f} s wall, start-up included; "
              f"adaptor's own longest stall {1e3 * stall:.0f} ms)"
              + ("" if rc == 0 else f"  exit {rc}"))
    a, b = results["chunked"], results["python-can"]
    print(f"  CPU ratio python-can / chunked: x{b[3] / max(a[3], 1e-9):.1f}")


def bench_memory() -> None:
    sizes = [int(s) for s in os.environ.get("BENCH_MEM_FRAMES", "500000,2000000").split(",")]
    print("peak memory of pixart capture --from-log (ru_maxrss of the subprocess):")
    for n in sizes:
        log = make_log(OUT / f"replay_{n}.log", n, seed=1)
        peaks = []
        for _ in range(RUNS or 3):
            _, _, rss, rc = _run([str(PIXART), "-q", "capture", "--from-log", str(log),
                                  "-o", str(OUT / "mem.json")])
            assert rc == 0
            peaks.append(rss)
        print(f"  {n:>10,} frames ({log.stat().st_size / 1e6:5.0f} MB log): "
              f"{statistics.median(peaks) / 1024:6.1f} MB peak")


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    parts = os.environ.get("BENCH_PARTS", "replay,live,memory").split(",")
    for name, fn in (("replay", bench_replay), ("live", bench_live), ("memory", bench_memory)):
        if name in parts:
            fn()


if __name__ == "__main__":
    main()
