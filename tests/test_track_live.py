"""``pixart track`` on a live bus: a simulated driving run played through the fake slcan adaptor.

The adaptor paces the frames at the simulated bus rate, so the robots move in real time; the live
loop stamps each frame with its host receive time. Checked: the robots are found and named, their
poses agree with a replay of the same log (same frames, other time stamps: within a few mm), each
line arrives soon after its frame (the latency figures themselves come from bench/bench_track.py,
not from a timed test).
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from pixart_cli import io
from pixart_cli.capture.stage import log_blocks
from pixart_cli.models.rig import Rig
from pixart_cli.models.truth import Truth
from pixart_cli.testing.fake_slcan import FakeSlcan, slcan_line
from pixart_cli.track import stage as track
from tests.conftest import run_cli
from tests.test_track_sim import read_lines, true_calib


def slcan_lines(log: Path) -> tuple[list[bytes], float]:
    """The log's frames as slcan lines, and its frame rate (frames/s)."""
    lines, t = [], []
    for block in log_blocks(str(log)):
        for cid, data in zip(block.can_id.tolist(), block.data, strict=True):
            lines.append(slcan_line(int(cid), bytes(data)))
        t.append(block.t_s)
    ts = np.concatenate(t)
    return lines, len(ts) / float(ts[-1] - ts[0])


@pytest.mark.slow
def test_live_through_fake_slcan_names_robots_and_matches_replay(tmp_path: Path) -> None:
    sim = tmp_path / "sim"
    run_cli(["simulate", "--preset", "ceiling4", "--out", sim, "--presses", "0", "--robots", "2",
             "--duration-s", "6", "--seed", "4"])
    truth = io.read_model(sim / "truth.json", Truth)
    rig = io.read_model(sim / "rig.json", Rig)
    calib = true_calib(truth)
    lines, rate = slcan_lines(sim / "capture.log")
    stop = threading.Event()
    with FakeSlcan(rate_hz=rate, lines=lines) as dev:
        watcher = threading.Thread(target=lambda: (dev.wait_done(30), stop.set()), daemon=True)
        watcher.start()
        run = track.live("slcan", dev.port, rig, calib, str(tmp_path / "live.jsonl"), stop=stop,
                         duration_s=30)
        dropped, sent = dev.dropped, dev.sent
    assert dropped <= 0.01 * sent  # the adaptor's FIFO only overflows when this machine stalls
    live = read_lines(tmp_path / "live.jsonl")
    assert {ln.robot for ln in live} == {"tb1", "tb2"}
    assert run.poses == len(live) > 0.8 * 2 * 100 * 5  # both robots at the camera rate for > 5 s
    # lines come out while the run goes on, not at its end (the latency figures, p50 and p99, are
    # measured by bench/bench_track.py on a quiet machine, not asserted here)
    assert float(np.median(run.latency_s)) < 0.2
    # the same frames replayed: the same path up to the time stamps (a frame's receive time in
    # the live run is when the pty delivered it, so compare positions along the path)
    track.replay(str(sim / "capture.log"), rig, calib, str(tmp_path / "replay.jsonl"))
    rep = read_lines(tmp_path / "replay.jsonl")
    for name in ("tb1", "tb2"):
        a = np.array([[ln.x_m, ln.y_m] for ln in live if ln.robot == name])
        b = np.array([[ln.x_m, ln.y_m] for ln in rep if ln.robot == name])
        d = np.min(np.linalg.norm(a[::10, None, :] - b[None, :, :], axis=2), axis=1)
        assert np.percentile(d, 95) < 0.005, name
