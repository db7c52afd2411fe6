"""Kill tests: a ``pixart capture`` subprocess fed by the fake slcan adaptor, stopped by SIGTERM or
killed by SIGKILL mid-capture; the file validates and holds the frames up to the flush point."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from pixart_cli.formats.capture import CaptureStatus, iter_capture, read_capture
from pixart_cli.testing.fake_slcan import FakeSlcan, sequence_index
from tests.conftest import run_killed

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
    flushed: list[int] = []

    def under_way() -> bool:   # two chunks flushed: the capture is well under way
        chunks, frames = _on_disk(out)
        flushed[:] = [frames]
        return chunks >= 2

    with FakeSlcan(rate_hz=3000, fifo_frames=10**7) as fake:  # deep FIFO: no drops on a loaded CI box
        code, err = run_killed([str(PIXART), "capture", "--interface", "slcan", "--channel", fake.port,
                                "--bitrate", "1000000", "-o", str(out)], sig, under_way,
                               timeout=30, after=20)
        sent = fake.sent
        assert fake.dropped == 0
    check = subprocess.run([str(PIXART), "validate", str(out)], capture_output=True, text=True)
    assert check.returncode == 0, check.stderr
    got = _indices(out)
    assert got == list(range(len(got)))  # in order, nothing missing, nothing extra
    assert flushed[0] <= len(got) <= sent
    status, _ = read_capture(out)
    if sig == signal.SIGTERM:
        assert code == 0, err
        assert status.trailer is not None and status.trailer.stop_reason == "signal"
        assert status.trailer.frames == len(got)
    else:
        assert code == -signal.SIGKILL
        assert status.trailer is None and "no trailer" in check.stderr + check.stdout
