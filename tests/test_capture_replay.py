"""capture --from-log: every python-can format, the fast candump parser against python-can's reader,
bad-input accounting, --strict, exit codes, the chunk encoding and the worked example."""

from __future__ import annotations

import gzip
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import orjson
import pytest

from pixart_cli import protocol
from pixart_cli.capture.logs import iter_log
from pixart_cli.capture.stage import make_header, replay
from pixart_cli.errors import EXIT_INVALID_INPUT, EXIT_RUNTIME, EXIT_USAGE
from pixart_cli.formats.capture import CaptureWriter, ChunkArrays, read_capture
from pixart_cli.testing.fake_slcan import sequence_frame, sequence_index
from tests.conftest import run_cli

# python-can's text writers print 6 decimals (1 us); a Unix time near 1.7e9 s is a double with a
# 2.4e-7 s step, so one rounding on each side stays below 1.5 us.
# .db (sqlite) and .blf store the double itself (blf: in ns), so they are far inside the bound.
TIME_TOL_S = {"log": 1.5e-6, "asc": 1.5e-6, "blf": 1.5e-6, "csv": 1.5e-6, "trc": 1.5e-6, "db": 1.5e-6}
WRITERS = {"log": can.CanutilsLogWriter, "asc": can.ASCWriter, "blf": can.BLFWriter,
           "csv": can.CSVWriter, "trc": can.TRCWriter, "db": can.SqliteWriter}


def _messages(n: int, seed: int = 1) -> list[can.Message]:
    rng = np.random.default_rng(seed)
    t = 1_700_000_000.0 + np.cumsum(rng.uniform(1e-4, 2e-3, n))
    out = []
    for k in range(n):
        cid, data = sequence_frame(k)
        out.append(can.Message(timestamp=float(t[k]), arbitration_id=cid, is_extended_id=False,
                               data=data, channel="can0"))
    return out


def _write(path: Path, msgs: list[can.Message]) -> None:
    writer = WRITERS[path.suffix.lstrip(".")](str(path))
    for m in msgs:
        writer.on_message_received(m)
    if isinstance(writer, can.SqliteWriter):
        # its writer thread commits in batches, and stop() drops what is still queued (python-can
        # 4.6), so wait until every message is committed first
        import time

        deadline = time.monotonic() + 30
        while writer.num_frames < len(msgs) and time.monotonic() < deadline:
            time.sleep(0.02)
    writer.stop()


def _frames(path: Path) -> dict[str, list]:
    status, chunks = read_capture(path)
    assert status.complete, status.describe()
    out: dict[str, list] = {}
    for c in chunks:
        for k, v in c.items():
            if isinstance(v, list):
                out.setdefault(k, []).extend(v)
    return out


@pytest.mark.parametrize("suffix", sorted(WRITERS))
def test_replay_equals_frames_written_by_python_can(tmp_path: Path, suffix: str) -> None:
    msgs = _messages(700)
    log = tmp_path / f"cap.{suffix}"
    _write(log, msgs)
    out = tmp_path / "raw.json"
    run_cli(["capture", "--from-log", log, "-o", out])
    got = _frames(out)
    assert got["can_id"] == [m.arbitration_id for m in msgs]
    assert got["data"] == [m.data.hex().upper() for m in msgs]
    t = np.array(got["t_s"])
    t0 = np.array([m.timestamp for m in msgs])
    # .asc stores times relative to its start line: compare relative times as well as absolute.
    assert np.abs((t - t[0]) - (t0 - t0[0])).max() < TIME_TOL_S[suffix]
    assert np.abs(t - t0).max() < (1.0 if suffix == "asc" else TIME_TOL_S[suffix])
    assert [sequence_index(a, b) for a, b in zip(got["xa"], got["xb"], strict=True)] == list(range(700))


@pytest.mark.parametrize("suffix", ["log", "asc"])
def test_replay_gzip(tmp_path: Path, suffix: str) -> None:
    msgs = _messages(200, seed=3)
    plain = tmp_path / f"cap.{suffix}"
    _write(plain, msgs)
    packed = tmp_path / f"cap.{suffix}.gz"
    packed.write_bytes(gzip.compress(plain.read_bytes()))
    run_cli(["capture", "--from-log", plain, "-o", tmp_path / "a.json"])
    run_cli(["capture", "--from-log", packed, "-o", tmp_path / "b.json"])
    a, b = _frames(tmp_path / "a.json"), _frames(tmp_path / "b.json")
    assert a == b and len(a["t_s"]) == 200


def _mixed_log(path: Path, n: int, seed: int) -> None:
    """A candump -L log from python-can's writer (with R/T suffixes): camera ids, other ids, short DLCs."""
    rng = np.random.default_rng(seed)
    t = 1_600_000_000.0 + np.cumsum(rng.uniform(1e-5, 1e-2, n))
    with can.CanutilsLogWriter(str(path)) as w:
        for k in range(n):
            cid = int(rng.choice([0x64 + int(rng.integers(0, 40)), int(rng.integers(0, 0x800))]))
            dlc = 8 if rng.random() < 0.8 else int(rng.integers(0, 9))
            w.on_message_received(can.Message(
                timestamp=float(t[k]), arbitration_id=cid, is_extended_id=False, is_rx=bool(rng.random() < 0.5),
                data=rng.integers(0, 256, dlc).astype(np.uint8).tobytes(), channel="slcan0"))


@pytest.mark.parametrize("suffix_kept", [True, False])
def test_fast_candump_parser_equals_logreader(tmp_path: Path, suffix_kept: bool) -> None:
    log = tmp_path / "mixed.log"
    _mixed_log(log, 3000, seed=7 if suffix_kept else 8)
    if not suffix_kept:  # plain candump -L: drop candump -x's " R" / " T"
        log.write_text("".join(line[:-3] + "\n" for line in log.read_text().splitlines(keepends=True)))
    ref = [m for m in can.LogReader(str(log))]
    blocks = list(iter_log(str(log), "candump"))
    t = np.concatenate([b.t_s for b, _, _ in blocks])
    ids = np.concatenate([b.can_id for b, _, _ in blocks])
    dlc = np.concatenate([b.dlc for b, _, _ in blocks])
    data = np.concatenate([b.data for b, _, _ in blocks])
    assert not any(ev for _, ev, _ in blocks)
    assert len(ref) == len(t) == 3000
    assert t.tolist() == [m.timestamp for m in ref]  # exact: both are the correctly rounded double
    assert ids.tolist() == [m.arbitration_id for m in ref]
    assert dlc.tolist() == [m.dlc for m in ref]
    assert [bytes(d[:n]) for d, n in zip(data, dlc, strict=True)] == [bytes(m.data) for m in ref]


def test_fast_parser_blocks_and_layouts(tmp_path: Path) -> None:
    """Tiny blocks (lines split across reads), mixed widths and CRLF give the same frames."""
    from pixart_cli.capture.candump import iter_blocks

    lines = [f"({1_500_000_000 + k * 0.37:.6f}) {'can' + str(k % 3) * (k % 4)} "
             f"{0x64 + k % 50:03X}#{(k * 2654435761) % (1 << 64):016X}\n" for k in range(500)]
    lines[10] = lines[10].replace("\n", "\r\n")
    lines[20] = "(5.000000) vcan0 070#0011223344556677 T\n"
    log = tmp_path / "w.log"
    log.write_text("".join(lines))
    ref = list(can.LogReader(str(log)))
    with open(log, "rb") as fh:
        blocks = list(iter_blocks(fh, block_bytes=97))
    t = np.concatenate([b.t_s for b, _, _ in blocks])
    assert t.tolist() == [m.timestamp for m in ref]
    assert np.concatenate([b.can_id for b, _, _ in blocks]).tolist() == [m.arbitration_id for m in ref]


BAD_LOG = """\
(1700000000.000000) can0 068#0331027701B20273
(1700000000.000100) can0 069#02EE023200FF03FF
this is not candump
(1700000000.000200) can0 068#03310277
(1700000000.000300) can0 068#R
(1700000000.000400) can0 068##10331027701B20273
(1700000000.000500) can0 20000080#0000000000000000
DROPCOUNT: dropped 7 CAN frames on 'can0' socket (total drops 7)
(1700000000.000600) can0 0000ABCD#0011
(1700000000.000700) can0 123#00
(1700000000.000800) can0 068#0331027
(1700000000.000900) can0 06A#0102030405060708
"""


def test_bad_lines_are_counted_and_valid_ones_kept(tmp_path: Path) -> None:
    log = tmp_path / "bad.log"
    log.write_text(BAD_LOG)
    out = tmp_path / "raw.json"
    run_cli(["capture", "--from-log", log, "-o", out])
    got = _frames(out)
    status, _ = read_capture(out)
    tr = status.trailer
    assert tr is not None
    assert got["can_id"] == [0x68, 0x69, 0x123, 0x6A]
    assert tr.frames == 4
    assert tr.malformed == 3 and tr.malformed_lines == [3, 4, 11]  # garbage, DLC 4 on a camera id, odd hex
    assert (tr.remote_frames, tr.fd_frames, tr.error_frames, tr.dropcount) == (1, 1, 1, 7)
    assert tr.unknown_ids == {"0000ABCD": 1, "123": 1}
    assert tr.lines == 12
    assert any(p.startswith("line 5: remote") for p in tr.problems)


def test_strict_names_the_first_bad_line(tmp_path: Path) -> None:
    log = tmp_path / "bad.log"
    log.write_text(BAD_LOG)
    out = tmp_path / "raw.json"
    result = run_cli(["capture", "--strict", "--from-log", log, "-o", out], expect=EXIT_INVALID_INPUT)
    assert "line 3:" in result.output and "--strict" in result.output
    status, _ = read_capture(out)  # what came before is still a readable capture
    assert status.trailer is not None and status.trailer.stop_reason == "invalid"
    clean = tmp_path / "clean.log"  # ids the rig does not use are not bad input, even extended ones
    lines = BAD_LOG.splitlines(keepends=True)
    clean.write_text("".join(lines[:2] + lines[8:10]))
    tr = replay(str(clean), None, str(out), strict=True)
    assert tr.frames == 3 and tr.unknown_ids == {"0000ABCD": 1, "123": 1}


def test_worked_example_decodes(tmp_path: Path, sample_rig_path: Path) -> None:
    log = tmp_path / "ex.log"
    log.write_text(BAD_LOG.splitlines(keepends=True)[0] + BAD_LOG.splitlines(keepends=True)[1])
    out = tmp_path / "raw.json"
    run_cli(["capture", "--rig", sample_rig_path, "--from-log", log, "-o", out])
    got = _frames(out)
    assert got["camera_id"] == [2, 2] and got["slot"] == [0, 2]
    assert (got["xa"], got["ya"], got["xb"], got["yb"]) == ([817, 750], [631, 562], [434, None], [627, None])
    tr = read_capture(out)[0].trailer
    assert tr is not None and (tr.points, tr.absent_points) == (3, 1)
    cams = {c.camera_id: c for c in tr.cameras}
    assert cams[2].seen and cams[2].name == "cam02" and not cams[0].seen  # rig cameras never seen


def test_health_silence_stuck_axis_and_rig_mismatch(tmp_path: Path, sample_rig_path: Path) -> None:
    lines = []
    for k in range(400):  # 100 Hz, 4 s
        t = 1_700_000_000 + k * 0.01
        for cam in (0, 1, 5):
            if cam == 1 and 100 <= k < 150:  # camera 1 silent for 0.5 s
                continue
            x = 500 if cam == 0 else 300 + k % 200  # camera 0: x never changes
            payload = protocol.encode_payload(x, 200 + k % 300, 0, 1023)
            lines.append(f"({t:.6f}) can0 {0x64 + 2 * cam:03X}#{payload.hex().upper()}\n")
    log = tmp_path / "h.log"
    log.write_text("".join(lines))
    out = tmp_path / "raw.json"
    # rig cameras 2 and 3 are silent while camera_id 5 (no rig camera) speaks: exit 3 naming the
    # fix, the file kept for inspection (capture/ids.partial_mismatch)
    res = run_cli(["capture", "--rig", sample_rig_path, "--from-log", log, "-o", out], expect=3)
    assert "cam02 (camera_id 2), cam03 (camera_id 3)" in res.output and "did: 5 (CAN ids 0x6e" in res.output
    tr = read_capture(out)[0].trailer
    assert tr is not None
    cams = {c.camera_id: c for c in tr.cameras}
    assert cams[0].stuck_axis == "x" and cams[1].stuck_axis is None
    assert cams[1].silent_count == 1
    (start, end), = cams[1].silent_periods
    assert start == pytest.approx(1_700_000_000.99) and end == pytest.approx(1_700_000_001.50)
    assert cams[0].rate_hz == pytest.approx(100.0, rel=1e-6)
    assert not cams[5].in_rig and cams[5].frames == 400
    assert not cams[2].seen and not cams[3].seen


def test_bad_input_exit_codes(tmp_path: Path) -> None:
    garbage = tmp_path / "x.xyz"
    garbage.write_bytes(b"\x00\x01 no log here\n")
    assert "unknown log format" in run_cli(["capture", "--from-log", garbage, "-o", tmp_path / "o.json"],
                                           expect=EXIT_INVALID_INPUT).output
    for name, content in (("broken.blf", b"LOGG" + bytes(range(200))), ("text.blf", b"not blf\n" * 20),
                          ("garbage.trc", b"garbage\n"), ("garbage.asc", b"garbage\n")):
        (tmp_path / name).write_bytes(content)
        run_cli(["capture", "--from-log", tmp_path / name, "-o", tmp_path / "o.json"],
                expect=EXIT_INVALID_INPUT)
    run_cli(["capture", "--from-log", tmp_path / "missing.log", "-o", tmp_path / "o.json"],
            expect=EXIT_INVALID_INPUT)
    run_cli(["capture", "--from-log", garbage, "--format", "nope", "-o", tmp_path / "o.json"],
            expect=EXIT_INVALID_INPUT)
    mf4 = tmp_path / "x.mf4"  # python-can reads .mf4 only with asammdf, which is not installed here
    mf4.write_bytes(b"MDF     4.10")
    try:
        import asammdf  # noqa: F401
    except ImportError:
        assert "not installed" in run_cli(["capture", "--from-log", mf4, "-o", tmp_path / "o.json"],
                                          expect=EXIT_INVALID_INPUT).output
    log = tmp_path / "ok.log"
    log.write_text(BAD_LOG.splitlines(keepends=True)[0])
    blocker = tmp_path / "file"
    blocker.write_text("")
    result = run_cli(["capture", "--from-log", log, "-o", blocker / "raw.json"], expect=EXIT_RUNTIME)
    assert "cannot write" in result.output
    run_cli(["capture", "-o", tmp_path / "o.json"], expect=EXIT_USAGE)
    run_cli(["capture", "--from-log", log, "--interface", "virtual", "-o", tmp_path / "o.json"],
            expect=EXIT_USAGE)


def test_format_override_and_sniffing(tmp_path: Path) -> None:
    msgs = _messages(50)
    log = tmp_path / "cap.log"
    _write(log, msgs)
    txt = tmp_path / "cap.txt"
    shutil.copy(log, txt)
    run_cli(["capture", "--from-log", txt, "-o", tmp_path / "a.json"])  # sniffed as candump
    run_cli(["capture", "--from-log", log, "--format", "canutils", "-o", tmp_path / "b.json"])
    a, b = _frames(tmp_path / "a.json"), _frames(tmp_path / "b.json")
    assert a == b and len(a["t_s"]) == 50


def test_chunk_arrays_encode_like_lists(tmp_path: Path) -> None:
    """The numpy fast path writes the same JSON values as write_chunk on plain lists."""
    rng = np.random.default_rng(5)
    n = 300
    dlc = rng.integers(0, 9, n)
    dlc[:200] = 8
    data = rng.integers(0, 256, (n, 8)).astype(np.uint8)
    for i in range(n):
        data[i, dlc[i]:] = 0
    pts = rng.integers(0, 70_000, (n, 4))
    pts[:100] %= 1024
    arrays = ChunkArrays(
        t_s=1.7e9 + rng.random(n), can_id=rng.integers(0, 0x800, n), dlc=dlc, data=data,
        camera_id=rng.integers(0, 16, n), slot=rng.integers(0, 2, n) * 2, points=pts,
        not_camera=rng.random(n) < 0.2, absent_a=rng.random(n) < 0.5, absent_b=rng.random(n) < 0.5)
    arrays.absent_a |= arrays.not_camera
    arrays.absent_b |= arrays.not_camera
    header = make_header({"kind": "log"}, None, None)
    with CaptureWriter(tmp_path / "c.json", header) as w:
        w.write_chunk_arrays(arrays)
        for lo, hi in ((0, 100), (100, n)):  # the first 100 rows fit the table, the rest do not
            sl = slice(lo, hi)
            nc, aa, ab = arrays.not_camera[sl], arrays.absent_a[sl], arrays.absent_b[sl]
            w.write_chunk({
                "t_s": arrays.t_s[sl].tolist(), "can_id": arrays.can_id[sl].tolist(),
                "dlc": dlc[sl].tolist(),
                "data": [bytes(d[:k]).hex().upper() for d, k in zip(data[sl], dlc[sl], strict=True)],
                "camera_id": [None if m else int(v) for v, m in zip(arrays.camera_id[sl], nc, strict=True)],
                "slot": [None if m else int(v) for v, m in zip(arrays.slot[sl], nc, strict=True)],
                "xa": [None if m else int(v) for v, m in zip(pts[sl, 0], aa, strict=True)],
                "ya": [None if m else int(v) for v, m in zip(pts[sl, 1], aa, strict=True)],
                "xb": [None if m else int(v) for v, m in zip(pts[sl, 2], ab, strict=True)],
                "yb": [None if m else int(v) for v, m in zip(pts[sl, 3], ab, strict=True)],
            })
    lines = (tmp_path / "c.json").read_bytes().splitlines()
    fast = orjson.loads(lines[1])
    slow = [orjson.loads(lines[2]), orjson.loads(lines[3])]
    for key in fast:
        if key in ("type", "seq"):
            continue
        assert fast[key] == slow[0][key] + slow[1][key], key
    # pixels above 65,535 (to reach the encoder's non-table path) cannot come off the wire (u16):
    # every capture reader refuses them (formats.chunk.check_chunk)
    res = run_cli(["validate", tmp_path / "c.json"], expect=3)
    assert "expected an integer pixel 0..65535 or null" in res.output


def test_kernel_filters_pass_exactly_the_camera_ids() -> None:
    from pixart_cli.capture.live import kernel_filters

    assert protocol.id_mask_filters(0x64, 0x83) == [(0x64, 0x7FC), (0x68, 0x7F8), (0x70, 0x7F0), (0x80, 0x7FC)]
    assert [(f["can_id"], f["can_mask"]) for f in kernel_filters(None)] == protocol.id_mask_filters(0x64, 0x83)
    rng = np.random.default_rng(2)
    every = np.arange(0x800)
    for lo, hi in [(0, 0x7FF), (0x100, 0x100), *[sorted(rng.integers(0, 0x800, 2)) for _ in range(30)]]:
        pairs = protocol.id_mask_filters(int(lo), int(hi))
        passed = np.zeros(0x800, bool)
        for cid, mask in pairs:
            passed |= (every & mask) == (cid & mask)
        assert np.array_equal(passed, (every >= lo) & (every <= hi)), (lo, hi)


def test_replay_library_returns_trailer(tmp_path: Path) -> None:
    log = tmp_path / "a.log"
    _write(log, _messages(30))
    trailer = replay(str(log), None, str(tmp_path / "o.json"))
    assert trailer.frames == 30 and trailer.stop_reason == "end"
    assert sum(c.frames for c in trailer.cameras) == 30


SAMPLE_LOG = Path(__file__).parent.parent / "samples" / "capture.log.gz"


@pytest.mark.slow
@pytest.mark.skipif(not SAMPLE_LOG.exists(), reason="samples/capture.log.gz not generated yet")
def test_sample_capture_replays_like_logreader(tmp_path: Path) -> None:
    rig = Path(__file__).parent.parent / "samples" / "rig.json"
    out = tmp_path / "raw.json"
    run_cli(["capture", "--rig", rig, "--from-log", SAMPLE_LOG, "-o", out])
    run_cli(["validate", out])
    got = _frames(out)
    ref = [m for m in can.LogReader(str(SAMPLE_LOG))
           if not (m.is_error_frame or m.is_remote_frame or m.is_fd or m.is_extended_id
                   or (0x64 <= m.arbitration_id < 0x64 + 32 and m.dlc != 8))]  # what capture keeps
    assert got["t_s"] == [m.timestamp for m in ref]
    assert got["can_id"] == [m.arbitration_id for m in ref]


def test_candump_from_stdin(tmp_path: Path) -> None:
    """`candump -L can0 | pixart capture --from-log - -o raw.json`."""
    out = tmp_path / "raw.json"
    run_cli(["capture", "--from-log", "-", "-o", out], input=BAD_LOG.encode())
    assert _frames(out)["can_id"] == [0x68, 0x69, 0x123, 0x6A]


def test_health_does_not_depend_on_block_boundaries() -> None:
    """The same frames fed in one block or in many small ones give the same health report."""
    from pixart_cli.capture.health import HealthTracker

    rng = np.random.default_rng(11)
    n = 5000
    cam = rng.integers(0, 6, n)
    t = np.sort(1.7e9 + rng.uniform(0, 60, n))  # sparse enough to have silent gaps
    slot = rng.integers(0, 2, n) * 2
    pts = rng.integers(0, 1024, (n, 4))
    aa, ab = rng.random(n) < 0.4, rng.random(n) < 0.6
    whole = HealthTracker(None)
    whole.add(t, cam, slot, pts, aa, ab)
    parts = HealthTracker(None)
    cuts = np.sort(rng.choice(np.arange(1, n), 40, replace=False))
    for lo, hi in zip([0, *cuts], [*cuts, n], strict=True):
        parts.add(t[lo:hi], cam[lo:hi], slot[lo:hi], pts[lo:hi], aa[lo:hi], ab[lo:hi])
    a, b = whole.report(), parts.report()
    assert [c.model_dump() for c in a] == [c.model_dump() for c in b]
    assert sum(c.frames for c in a) == n and any(c.silent_count for c in a)
    for c in a:  # independent check of the counts
        sel = cam == c.camera_id
        assert c.absent_points == int(aa[sel].sum() + ab[sel].sum())
        assert c.first_s == t[sel][0] and c.last_s == t[sel][-1]
        gaps = np.diff(t[sel])
        assert c.silent_count == int((gaps > 0.05).sum())


@pytest.mark.parametrize("int_digits", [1, 10, 11, 12])
def test_fast_parser_timestamp_widths_equal_logreader(tmp_path: Path, int_digits: int) -> None:
    """Equal-length blocks with 1..12 integer digits (8, 16 and 24-byte SWAR words): the times are
    python-can's float(text) exactly; 12 digits reach past 2**53 us and take the per-line path."""
    rng = np.random.default_rng(int_digits)
    n = 400
    whole = rng.integers(10 ** (int_digits - 1) if int_digits > 1 else 0, 10 ** int_digits, n)
    frac = rng.integers(0, 1_000_000, n)
    whole[:3] = 10 ** int_digits - 1  # the largest integer part, 999...9.999999
    frac[:3] = 999_999
    lines = [f"({w:0{int_digits}d}.{f:06d}) can0 {0x64 + k % 32:03X}#{int(rng.integers(0, 1 << 62)):016X}\n"
             for k, (w, f) in enumerate(zip(whole.tolist(), frac.tolist(), strict=True))]
    log = tmp_path / "w.log"
    log.write_text("".join(lines))
    ref = list(can.LogReader(str(log)))
    blocks = list(iter_log(str(log), "candump"))
    t = np.concatenate([b.t_s for b, _, _ in blocks])
    assert len(ref) == n and t.tolist() == [m.timestamp for m in ref]
    data = np.concatenate([b.data for b, _, _ in blocks])
    assert [bytes(d) for d in data] == [bytes(m.data) for m in ref]


def test_fast_parser_equals_line_parser_on_damaged_equal_length_lines() -> None:
    """Blocks of equal-length lines with random damage (a wrong character anywhere, a newline inside
    the interface name, CR, suffixes): the vectorised parse equals the per-line regular expression
    (parse_line) applied to every line, frames and events alike."""
    from pixart_cli.capture.candump import parse_block, parse_line
    from pixart_cli.capture.sink import Event

    rng = np.random.default_rng(21)
    chars = b"0123456789abcdefABCDEFxX#()., \r\tRT\n"
    for trial in range(150):
        base = [bytearray(f"({1_700_000_000 + k}.{int(rng.integers(0, 10**6)):06d}) slcan0 "
                          f"{int(rng.integers(0, 0x800)):03X}#{int(rng.integers(0, 1 << 63)):016X}".encode())
                for k in range(40)]
        for _ in range(int(rng.integers(0, 4))):
            row = base[int(rng.integers(0, len(base)))]
            row[int(rng.integers(0, len(row)))] = chars[int(rng.integers(0, len(chars)))]
        if trial % 3 == 0:
            base = [b + b" T" for b in base]
        if trial % 5 == 0:
            base = [b + b"\r" for b in base]
        buf = b"\n".join(bytes(b) for b in base) + b"\n"
        block, events, nlines = parse_block(buf, 1)
        texts = buf.decode("latin-1").split("\n")[:-1]
        assert nlines == len(texts)
        want_frames, want_events = [], []
        for i, text in enumerate(texts, start=1):
            res = parse_line(text.rstrip("\r"), i)
            if isinstance(res, Event):
                want_events.append((res.where, res.kind, res.text, res.value))
            elif res is not None:
                want_frames.append((i, res[0], res[1], res[2]))
        got = [(int(w), float(t), int(c), bytes(d[:k]))
               for w, t, c, d, k in zip(block.where, block.t_s, block.can_id, block.data, block.dlc, strict=True)]
        assert got == want_frames, trial
        assert [(e.where, e.kind, e.text, e.value) for e in events] == want_events, trial


# --- issue 12 (low): bad lines of text logs, truncated BLF, replay stopped by a signal ---------

def _payload_text(fmt: str, data: bytes) -> str:
    """How each python-can writer spells a payload on its line."""
    import base64

    if fmt == "csv":
        return base64.b64encode(data).decode()
    if fmt in ("log", "canutils"):
        return data.hex().upper()
    return " ".join(f"{b:02X}" for b in data)


def _spoiled(fmt: str, good: str) -> str:
    """A payload each reader fails on: hex digits 'ZZ' (csv: not base64, decodes to no bytes)."""
    if fmt == "csv":
        return "!!!!"
    return "ZZ" + good[2:]


@pytest.mark.parametrize("fmt", ["asc", "trc", "csv", "canutils", "log"])
def test_bad_text_line_is_counted_and_skipped(tmp_path: Path, fmt: str) -> None:
    """A log written by python-can's own writer, spoiled at known lines (the first message, two
    adjacent ones, the last): without --strict each is a malformed line, named by its line number,
    and skipped, every other frame kept exactly as from the clean log; --strict is exit 3 naming the
    first. (python-can's text readers stop at the first line they cannot read; before, the whole
    log was refused, as 'message N'.)"""
    suffix = "log" if fmt == "canutils" else fmt
    msgs = _messages(400)
    good = tmp_path / f"good.{suffix}"
    _write(good, msgs)
    lines = good.read_text().splitlines(keepends=True)
    bad_msgs = [0, 150, 151, 399]
    bad_lines = []
    for k in bad_msgs:
        text = _payload_text(fmt, bytes(msgs[k].data))
        [i] = [i for i, ln in enumerate(lines) if text in ln and f"{msgs[k].arbitration_id:X}" in ln.upper()]
        lines[i] = lines[i].replace(text, _spoiled(fmt, text))
        bad_lines.append(i + 1)
    bad = tmp_path / f"bad.{suffix}"
    bad.write_text("".join(lines))
    opts = ["--format", "canutils"] if fmt == "canutils" else []
    run_cli(["capture", *opts, "--from-log", good, "-o", tmp_path / "good.json"])
    res = run_cli(["capture", *opts, "--from-log", bad, "-o", tmp_path / "bad.json"])
    assert "malformed 4" in res.output
    tr = read_capture(tmp_path / "bad.json")[0].trailer
    assert tr is not None and tr.stop_reason == "end"
    assert tr.malformed == 4 and tr.malformed_lines == bad_lines
    assert all(any(p.startswith(f"line {n}:") for p in tr.problems) for n in bad_lines), tr.problems
    assert tr.lines == len(lines)
    want = _frames(tmp_path / "good.json")
    keep = [i for i in range(400) if i not in bad_msgs]
    got = _frames(tmp_path / "bad.json")
    for key in ("t_s", "can_id", "xa", "ya", "xb", "yb"):
        assert got[key] == [want[key][i] for i in keep], key
    res = run_cli(["capture", *opts, "--strict", "--from-log", bad, "-o", tmp_path / "s.json"],
                  expect=EXIT_INVALID_INPUT)
    errors = [ln for ln in res.output.splitlines() if ": error: " in ln]
    assert len(errors) == 1 and f"line {bad_lines[0]}:" in errors[0] and "--strict" in errors[0]


def test_python_can_reader_warnings_are_counted_not_printed(tmp_path: Path) -> None:
    """python-can's trc reader drops a line it cannot split with a log warning: a malformed line
    here (its number in the trailer), not a line of python-can's on stderr."""
    good = tmp_path / "good.trc"
    _write(good, _messages(50))
    lines = good.read_text().splitlines(keepends=True)
    lines.insert(20, "   garbage\n")
    bad = tmp_path / "bad.trc"
    bad.write_text("".join(lines))
    res = run_cli(["capture", "--from-log", bad, "-o", tmp_path / "o.json"])
    assert "TRCReader" not in res.output
    tr = read_capture(tmp_path / "o.json")[0].trailer
    assert tr is not None and tr.frames == 50 and tr.malformed_lines == [21]


def _blf_prefix_count(path: Path) -> int:
    """Messages python-can's own reader finds in a (cut) BLF: the independent count."""
    with can.BLFReader(str(path)) as reader:
        return sum(1 for _ in reader)


def test_truncated_blf_is_reported(tmp_path: Path) -> None:
    """A BLF written by can.BLFWriter, cut at several offsets (inside the first container, at a
    container boundary, near the end, one byte short, and gzipped after the cut): the replay
    keeps what python-can reads (the first messages, exactly), ends the trailer with
    stop_reason 'truncated' and the cut in 'error', warns in one line; --strict is exit 3. The
    whole file is 'end'. (Before, every cut file was accepted as complete.)"""
    msgs = _messages(12_000)
    whole = tmp_path / "whole.blf"
    _write(whole, msgs)
    data = whole.read_bytes()
    run_cli(["capture", "--from-log", whole, "-o", tmp_path / "whole.json"])
    tr = read_capture(tmp_path / "whole.json")[0].trailer
    assert tr is not None and tr.stop_reason == "end" and tr.frames == 12_000
    want = _frames(tmp_path / "whole.json")
    second = data.index(b"LOBJ", data.index(b"LOBJ") + 4)   # the second log container's start
    for k, cut in enumerate([400, second, len(data) // 2, len(data) - 100, len(data) - 1]):
        part = tmp_path / f"cut{k}.blf"
        part.write_bytes(data[:cut])
        n = _blf_prefix_count(part)
        assert 0 < n <= 12_000   # one byte short: the last container's padding (all messages)
        src = part
        if k == 2:
            src = tmp_path / f"cut{k}.blf.gz"
            src.write_bytes(gzip.compress(data[:cut]))
        out = tmp_path / f"cut{k}.json"
        res = run_cli(["capture", "--from-log", src, "-o", out])
        warnings = [ln for ln in res.output.splitlines() if "WARNING" in ln]
        assert len(warnings) == 1 and "truncated" in warnings[0], res.output
        assert "stop: truncated" in res.output
        tr = read_capture(out)[0].trailer
        assert tr is not None and tr.stop_reason == "truncated" and tr.error and "truncated" in tr.error
        assert tr.frames == n
        got = _frames(out)
        assert got["t_s"] == want["t_s"][:n] and got["xa"] == want["xa"][:n]
        res = run_cli(["capture", "--strict", "--from-log", src, "-o", tmp_path / "s.json"],
                      expect=EXIT_INVALID_INPUT)
        assert "truncated" in res.output and "--strict" in res.output


def _candump_lines(k0: int, n: int) -> bytes:
    out = []
    for k in range(k0, k0 + n):
        cid, data = sequence_frame(k)
        out.append(f"({1_700_000_000 + k * 1e-4:.6f}) can0 {cid:03X}#{data.hex().upper()}\n")
    return "".join(out).encode()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_replay_stopped_by_a_signal_keeps_what_it_read(tmp_path: Path, sig: signal.Signals) -> None:
    """A real signal to a `pixart capture --from-log -` subprocess fed from a pipe (candump -L |
    pixart ...): it stops after the block it is reading, the file holds every frame read, in
    order, with a trailer saying stop_reason 'signal' and how many, one error line, exit 128 +
    the signal (130 / 143, the exit-code table), no traceback. (Before: SIGINT exit 130 undocumented,
    SIGTERM killed it with no trailer.)"""
    out = tmp_path / "raw.json"
    proc = subprocess.Popen([str(Path(sys.executable).with_name("pixart")), "capture", "--from-log", "-",
                             "-o", str(out)], stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdin is not None and proc.stderr is not None
    sent = 0
    batch = 20_000
    deadline = time.monotonic() + 60
    signalled_at = None
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            proc.stdin.write(_candump_lines(sent, batch))
            proc.stdin.flush()
            sent += batch
            if signalled_at is None and sent >= 400_000:   # several blocks in: mid-replay
                proc.send_signal(sig)
                signalled_at = sent
    except BrokenPipeError:
        pass
    rc = proc.wait(30)
    err = proc.stderr.read().decode()
    assert rc == 128 + int(sig), err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and f"interrupted by {sig.name}" in lines[0] and "Traceback" not in err
    status, _ = read_capture(out)
    assert status.complete and status.trailer is not None
    tr = status.trailer
    assert tr.stop_reason == "signal" and tr.error and f"after {tr.frames} frames" in tr.error
    assert f"after {tr.frames} frames" in lines[0]
    got = _frames(out)
    assert len(got["t_s"]) == tr.frames > 0 and tr.frames <= sent + batch   # + a write cut by the exit
    idx = [sequence_index(a, b) for a, b in zip(got["xa"], got["xb"], strict=True)]
    assert idx == list(range(tr.frames))   # every frame read, in order, none lost in between


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_replay_waiting_on_a_quiet_pipe_stops_at_the_signal(tmp_path: Path, sig: signal.Signals) -> None:
    """`candump | pixart capture --from-log -` on a bus gone quiet: the replay is blocked reading
    the pipe (which stays open) when the signal comes; it stops then, not at the next data, with
    the frames read written as above (the same exit code, trailer and order)."""
    out = tmp_path / "raw.json"
    proc = subprocess.Popen([str(Path(sys.executable).with_name("pixart")), "capture", "--from-log", "-",
                             "-o", str(out)], stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdin is not None and proc.stderr is not None
    proc.stdin.write(_candump_lines(0, 150_000))
    proc.stdin.flush()
    deadline = time.monotonic() + 60   # a first chunk on disk: the replay runs, then waits for data
    while not list(tmp_path.glob(".raw.json.*")) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(sig)
    try:
        rc = proc.wait(30)
    finally:
        proc.stdin.close()
        if proc.poll() is None:
            proc.kill()
    err = proc.stderr.read().decode()
    assert rc == 128 + int(sig), err
    tr = read_capture(out)[0].trailer
    assert tr is not None and tr.stop_reason == "signal" and 0 < tr.frames <= 150_000
    got = _frames(out)
    assert [sequence_index(a, b) for a, b in zip(got["xa"], got["xb"], strict=True)] == list(range(tr.frames))


def test_blf_of_a_logger_that_never_closed_it_is_reported(tmp_path: Path) -> None:
    """A can.BLFWriter killed before stop(): its whole containers are on disk, but the header
    still has the size of the header alone and the messages still buffered are lost. The replay
    keeps what is there and ends 'truncated', saying the logger did not close the file."""
    writer = can.BLFWriter(str(tmp_path / "live.blf"))
    for m in _messages(12_000):
        writer.on_message_received(m)
    writer.file.flush()
    part = tmp_path / "killed.blf"
    shutil.copy(tmp_path / "live.blf", part)   # the file as a killed logger leaves it
    writer.stop()
    n = _blf_prefix_count(part)
    assert 0 < n < 12_000
    res = run_cli(["capture", "--from-log", part, "-o", tmp_path / "o.json"])
    assert "did not close the file" in res.output
    tr = read_capture(tmp_path / "o.json")[0].trailer
    assert tr is not None and tr.stop_reason == "truncated" and tr.frames == n


@pytest.mark.parametrize("failing", ["chmod", "fdopen"])
def test_atomic_writer_open_failure_leaks_no_handle_nor_temp_file(tmp_path: Path, failing: str,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """EPERM from chmod (a vfat target) or a failing fdopen after mkstemp: RuntimeFailure, and
    neither the temporary file nor its descriptor stays behind (the file system refuses, not the writer)."""
    import errno
    import os

    import pixart_cli.formats.capture as fcap
    from pixart_cli.errors import RuntimeFailure

    def refuse(*args: object, **kwargs: object) -> None:
        raise PermissionError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(fcap.os, failing, refuse)
    fds = set(os.listdir("/proc/self/fd"))
    with pytest.raises(RuntimeFailure, match="cannot write"):
        CaptureWriter(tmp_path / "o.json", make_header({"kind": "log"}, None, None), atomic=True)
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    assert set(os.listdir("/proc/self/fd")) <= fds
