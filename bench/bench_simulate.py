"""Simulator throughput: the vectorised candump writer against python-can's own candump writer
(baseline, same frames, same run), then a streamed 16-camera simulation.

``python -m bench simulate``; ``BENCH_SIMULATE_S`` sets the simulated duration (default 300 s; the
1-hour benchmark capture is ``BENCH_SIMULATE_S=3600``).
"""

from __future__ import annotations

import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from pixart_cli.simulate.engine import Frames


def _frames(n: int) -> Frames:
    """n random standard-id DLC-8 frames over one minute, time-ordered."""
    rng = np.random.default_rng(0)
    t_us = 1_765_000_000_000_000 + np.sort(rng.integers(0, 60_000_000, n)).astype(np.int64)
    return Frames(t_us, rng.integers(0x64, 0x84, n).astype(np.int64),
                  rng.integers(0, 256, (n, 8)).astype(np.uint8))


def bench_writer(n: int = 200_000) -> None:
    import can

    from pixart_cli.simulate.writers import format_candump

    frames = _frames(n)
    start = time.perf_counter()
    ours = format_candump(frames)
    t_ours = time.perf_counter() - start
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "ref.log"
        start = time.perf_counter()
        writer = can.CanutilsLogWriter(str(path), channel="slcan0")
        for t, cid, data in zip(frames.t_us.tolist(), frames.can_id.tolist(), frames.data, strict=True):
            writer.on_message_received(can.Message(timestamp=t / 1e6, arbitration_id=cid,
                                                   is_extended_id=False, data=bytes(data)))
        writer.stop()
        t_ref = time.perf_counter() - start
        ref_lines = path.read_text().splitlines()
    # same content apart from python-can's ` R` direction suffix
    same = all(a == b.removesuffix(" R") for a, b in zip(ours.decode().splitlines(), ref_lines,
                                                          strict=True))
    print(f"candump writer: {n / t_ours / 1e6:.2f} M frames/s vs python-can CanutilsLogWriter "
          f"{n / t_ref / 1e6:.3f} M frames/s: x{t_ref / t_ours:.0f} (identical lines: {same})")


def bench_simulate(duration_s: float) -> None:
    from pixart_cli.simulate import stage as simulate

    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        truth = simulate.run(simulate.preset("ceiling16"), Path(tmp), presses=0, seed=1,
                             duration_s=duration_s)
        wall = time.perf_counter() - start
        size = (Path(tmp) / "capture.log").stat().st_size
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    n = truth.n_frames or 0
    print(f"simulate ceiling16 {duration_s:.0f} s: {n / 1e6:.2f} M frames, {len(truth.presses)} presses, "
          f"{size / 1e6:.0f} MB log in {wall:.1f} s ({n / wall / 1e6:.2f} M frames/s, "
          f"{duration_s / wall:.0f}x real time), peak RSS of this process {rss:.0f} MB")


def main() -> None:
    bench_writer()
    bench_simulate(float(os.environ.get("BENCH_SIMULATE_S", "300")))


if __name__ == "__main__":
    main()
