"""Kill tests: a ``pixart capture`` subprocess fed by the fake slcan adaptor, stopped by SIGTERM or
killed by SIGKILL mid-capture; the file validates and holds the frames up to the flush point."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pixart_cli.formats.capture import CaptureStatus, iter_capture, read_capture
from pixart_cli.testing.fake_slcan import FakeSlcan, sequence_index

PIXART = Path(sys.executable).parent / "pixart"


def _on_disk(path: Path) -> tuple[int, int]:
    """(chunks, frames) readable now (a torn last line is tolerated)."""
    if not path.exists() or path.stat().st_size == 0:
        return 0, 0
    status = CaptureStatus()
    try:
        for _ in iter_capture(path, status):
            pass
    except Exception:
        return 0, 0
    return status.chunks, status.frames


def _indices(path: Path) -> list[int]:
    _, chunks = read_capture(path)
    return [sequence_index(a, b) for c in chunks for a, b in zip(c["xa"], c["xb"], strict=True)]


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_killed_capture_validates_and_keeps_flushed_frames(tmp_path: Path, sig: signal.Signals) -> None:
    out = tmp_path / "raw.json"
    with FakeSlcan(rate_hz=3000, fifo_frames=10**7) as fake:  # deep FIFO: no drops on a loaded CI box
        proc = subprocess.Popen([str(PIXART), "capture", "--interface", "slcan", "--channel", fake.port,
                                 "--bitrate", "1000000", "-o", str(out)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            deadline = time.monotonic() + 30
            while _on_disk(out)[0] < 2:  # two chunks flushed: the capture is well under way
                assert proc.poll() is None, proc.communicate()
                assert time.monotonic() < deadline, "no chunk flushed in 30 s"
                time.sleep(0.02)
            flushed = _on_disk(out)[1]
            proc.send_signal(sig)
            _, err = proc.communicate(timeout=20)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        sent = fake.sent
        assert fake.dropped == 0
    check = subprocess.run([str(PIXART), "validate", str(out)], capture_output=True, text=True)
    assert check.returncode == 0, check.stderr
    got = _indices(out)
    assert got == list(range(len(got)))  # in order, nothing missing, nothing extra
    assert flushed <= len(got) <= sent
    status, _ = read_capture(out)
    if sig == signal.SIGTERM:
        assert proc.returncode == 0, err
        assert status.trailer is not None and status.trailer.stop_reason == "signal"
        assert status.trailer.frames == len(got)
    else:
        assert proc.returncode == -signal.SIGKILL
        assert status.trailer is None and "no trailer" in check.stderr + check.stdout
