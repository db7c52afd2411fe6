"""Live capture on python-can's virtual bus and through the fake slcan adaptor on a pty (both
readers): every frame arrives, in order, nothing extra; a vanishing adaptor; --reconnect."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import can
import pytest

from pixart_cli.capture.slcan import decode_lines
from pixart_cli.capture.stage import live
from pixart_cli.errors import EXIT_RUNTIME, EXIT_USAGE, RuntimeFailure
from pixart_cli.formats.capture import CaptureStatus, iter_capture, read_capture
from pixart_cli.testing.fake_slcan import FakeSlcan, sequence_frame, sequence_index, slcan_line
from tests.conftest import run_cli


def _indices(path: Path) -> list[int]:
    _, chunks = read_capture(path)
    return [sequence_index(a, b) for c in chunks
            for a, b, cam in zip(c["xa"], c["xb"], c["camera_id"], strict=True) if cam is not None]


def _wait_for(pred, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("timed out waiting")
        time.sleep(0.01)


def _frames_on_disk(path: Path) -> int:
    if not path.exists() or path.stat().st_size == 0:
        return 0
    status = CaptureStatus()
    try:
        for _ in iter_capture(path, status):
            pass
    except Exception:
        return 0
    return status.frames


def test_virtual_bus_every_frame_in_order(tmp_path: Path) -> None:
    n = 3000
    out = tmp_path / "raw.json"
    channel = f"pixart-test-{os.getpid()}-{time.monotonic_ns()}"

    def send() -> None:
        _wait_for(lambda: out.exists() and out.stat().st_size > 0)  # the capture's bus is open
        with can.Bus(interface="virtual", channel=channel) as bus:
            for k in range(n):
                cid, data = sequence_frame(k)
                bus.send(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
            bus.send(can.Message(arbitration_id=0x68, is_remote_frame=True, is_extended_id=False))

    sender = threading.Thread(target=send)
    sender.start()
    trailer = live("virtual", channel, None, str(out), max_frames=n, duration_s=30)
    sender.join()
    assert trailer.stop_reason == "frames"
    assert _indices(out) == list(range(n))
    status, chunks = read_capture(out)
    assert status.complete and status.frames == n
    assert [c for ch in chunks for c in ch["can_id"]] == [sequence_frame(k)[0] for k in range(n)]


@pytest.mark.parametrize("reader", ["chunked", "python-can"])
def test_pty_slcan_every_frame_in_order(tmp_path: Path, reader: str) -> None:
    n = 4000
    out = tmp_path / "raw.json"
    # A deep adaptor FIFO: this test is about order and completeness, not about keeping up under the
    # load of a shared CI machine (the benchmark measures that with a realistic FIFO).
    with FakeSlcan(rate_hz=2000, total=n, fifo_frames=10**7) as fake:
        trailer = live("slcan", fake.port, None, str(out), bitrate=1_000_000, max_frames=n, duration_s=30,
                       slcan_reader=reader,
                       bus_kwargs={"sleep_after_open": 0} if reader == "python-can" else None)
        assert fake.dropped == 0 and fake.sent == n
        assert "S8" in fake.commands and "O" in fake.commands
    assert trailer.frames == n and trailer.stop_reason == "frames"
    assert _indices(out) == list(range(n))
    assert trailer.malformed == 0 and trailer.unknown_ids == {}


def test_pty_slcan_odd_lines_are_counted(tmp_path: Path) -> None:
    lines = [slcan_line(*sequence_frame(k)) for k in range(10)]
    odd = [b"r0684\r", b"T123456788" + b"00" * 8 + b"\r", b"t0684AABBCCDD\r", b"d06880011223344556677\r",
           b"t1232ABCD\r", b"t06\r", b"V1013\r", b"\r", b"xyz\r"]
    out = tmp_path / "raw.json"
    with FakeSlcan(rate_hz=2000, lines=lines[:5] + odd + lines[5:], fifo_frames=10**7) as fake:
        trailer = live("slcan", fake.port, None, str(out), max_frames=11, duration_s=20)
        assert fake.dropped == 0
    assert _indices(out)[:5] == list(range(5)) and _indices(out)[5:10] == list(range(5, 10))
    assert trailer.remote_frames == 1 and trailer.fd_frames == 1
    assert trailer.unknown_ids == {"12345678": 1, "123": 1}
    assert trailer.malformed == 3  # DLC 4 on a camera id, a truncated line, an unknown line


def test_slcan_decode_lines_matches_python_can_parsing() -> None:
    """The vectorised slcan decode agrees with the frames python-can's parser builds."""
    lines = [slcan_line(*sequence_frame(k)) for k in range(50)] + [b"t07F3010203\r"]
    block, events, count = decode_lines(b"".join(lines), 12.5, 1)
    assert count == 51 and not events
    for i, line in enumerate(lines):
        text = line.decode()
        assert block.can_id[i] == int(text[1:4], 16)
        n = int(text[4])
        assert bytes(block.data[i, :n]) == bytes.fromhex(text[5:5 + 2 * n]) and block.dlc[i] == n
    assert block.where.tolist() == list(range(1, 52))


def test_adaptor_unplugged_keeps_frames_and_fails(tmp_path: Path) -> None:
    out = tmp_path / "raw.json"
    fake = FakeSlcan(rate_hz=1500)

    def unplug() -> None:
        _wait_for(lambda: _frames_on_disk(out) >= 1000)
        fake.unplug()

    t = threading.Thread(target=unplug)
    t.start()
    with pytest.raises(RuntimeFailure, match="bus lost"):
        live("slcan", fake.port, None, str(out), duration_s=30, flush_s=0.2)
    t.join()
    status, _ = read_capture(out)
    assert status.complete and status.trailer is not None and status.trailer.stop_reason == "bus_error"
    got = _indices(out)
    assert got == list(range(len(got))) and len(got) >= 1000
    assert len(got) <= fake.sent


def test_cli_bus_error_is_one_line_exit_1(tmp_path: Path) -> None:
    out = tmp_path / "raw.json"
    fake = FakeSlcan(rate_hz=1000)
    t = threading.Thread(target=lambda: (_wait_for(lambda: _frames_on_disk(out) > 0), fake.unplug()))
    t.start()
    result = run_cli(["capture", "--interface", "slcan", "--channel", fake.port, "-o", out,
                      "--duration", "30"], expect=EXIT_RUNTIME)
    t.join()
    errors = [line for line in result.output.splitlines() if "error" in line]
    assert len(errors) == 1 and "bus lost" in errors[0]
    run_cli(["validate", out])


def test_reconnect_after_the_adaptor_comes_back(tmp_path: Path) -> None:
    """The device path is a symlink (like /dev/serial/by-id); the adaptor vanishes and returns."""
    link = tmp_path / "ttyACM0"
    out = tmp_path / "raw.json"
    first = FakeSlcan(rate_hz=1000)
    link.symlink_to(first.port)
    second: list[FakeSlcan] = []

    def swap() -> None:
        _wait_for(lambda: _frames_on_disk(out) >= 300)
        first.unplug()
        time.sleep(0.3)
        fake = FakeSlcan(rate_hz=1000, total=500)
        second.append(fake)
        link.unlink()
        link.symlink_to(fake.port)

    t = threading.Thread(target=swap)
    t.start()
    stop = threading.Event()

    def stopper() -> None:
        try:
            _wait_for(lambda: bool(second) and second[0].wait_done(0.01), timeout=30)
            _wait_for(lambda: _frames_on_disk(out) > 0 and _indices(out)[-1:] == [499], timeout=10)
        finally:
            stop.set()

    s = threading.Thread(target=stopper)
    s.start()
    trailer = live("slcan", str(link), None, str(out), reconnect=True, stop=stop, duration_s=40,
                   flush_s=0.2)
    t.join()
    s.join()
    second[0].close()
    assert trailer.reconnects == 1 and trailer.stop_reason == "signal"
    got = _indices(out)
    # Frames still in the pty when the first adaptor vanished may be lost, as on a real unplug.
    m = len(got) - 500
    assert 300 <= m <= first.sent and got == list(range(m)) + list(range(500))


def test_live_usage_errors(tmp_path: Path) -> None:
    run_cli(["capture", "--interface", "nosuchbus", "--channel", "x", "-o", tmp_path / "o.json"],
            expect=EXIT_USAGE)
    run_cli(["capture", "--interface", "slcan", "--channel", str(tmp_path / "no-such-tty"), "-o",
             tmp_path / "o.json", "--duration", "1"], expect=EXIT_RUNTIME)
    assert not (tmp_path / "o.json").exists()  # nothing written when the bus cannot be opened
    with FakeSlcan() as fake:
        result = run_cli(["capture", "--interface", "slcan", "--channel", fake.port, "--bitrate", "12345",
                          "-o", tmp_path / "o.json"], expect=EXIT_USAGE)
    assert "not an slcan bit rate" in result.output
