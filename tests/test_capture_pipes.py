"""capture --from-log from a pipe: every python-can format written by python-can's own writers,
captured from the regular file, from a real FIFO fed by a thread, and through bash ``<(cat file)``,
gives the same frames and the same header digest (hashlib's SHA-256 of the file's bytes); a NUL
in a candump log's first block is refused early (one line, exit 3, no growth of the buffer)."""

from __future__ import annotations

import gzip
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import orjson
import pytest

from pixart_cli.capture.stage import replay
from pixart_cli.errors import EXIT_INVALID_INPUT
from tests.test_capture_replay import _frames, _messages, _write

TIMEOUT_S = 120
N = 2_000
FORMATS = {"asc": "asc", "blf": "blf", "log": "candump", "trc": "trc", "csv": "csv"}
PIXART = str(Path(sys.executable).with_name("pixart"))


def _header(path: Path) -> tuple[dict, bytes]:
    line = path.read_bytes().split(b"\n", 1)[0]
    return orjson.loads(line), line


def _feed_fifo(fifo: Path, data: bytes) -> threading.Thread:
    """A thread writing ``data`` into the FIFO (its open blocks until the reader opens it)."""
    def run() -> None:
        with open(fifo, "wb") as fh:
            for k in range(0, len(data), 4096):   # small writes: the reader sees a stream
                fh.write(data[k:k + 4096])
    feeder = threading.Thread(target=run, daemon=True)
    feeder.start()
    return feeder


def _replay_fifo(tmp_path: Path, data: bytes, fmt: str, out: Path) -> None:
    fifo = tmp_path / "log.fifo"
    if fifo.exists():
        fifo.unlink()
    os.mkfifo(fifo)
    feeder = _feed_fifo(fifo, data)
    error: list[BaseException] = []

    def run() -> None:
        try:
            replay(str(fifo), None, str(out), fmt=fmt)
        except BaseException as exc:   # noqa: BLE001 - handed to the test thread
            error.append(exc)
    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    worker.join(TIMEOUT_S)
    assert not worker.is_alive(), f"replay of a FIFO ({fmt}) did not end in {TIMEOUT_S} s"
    feeder.join(5)
    assert not error, error


def _capture_bash_pipe(log: Path, fmt: str, out: Path, expect: int = 0) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        ["bash", "-c", 'exec "$0" capture -q --from-log <(cat "$1") --format "$2" -o "$3"',
         PIXART, str(log), fmt, str(out)],
        capture_output=True, text=True, timeout=TIMEOUT_S)
    assert proc.returncode == expect, proc.stderr
    return proc


@pytest.mark.parametrize("suffix", sorted(FORMATS) + ["asc.gz", "blf.gz"])
def test_file_fifo_and_process_substitution_agree(tmp_path: Path, suffix: str) -> None:
    """Before: <(cat x.asc) kept 4,840 of 4,904 frames (exit 0), trc 0, csv 4,813, blf was
    refused, and every piped header had sha256 null."""
    base = suffix.removesuffix(".gz")
    fmt = FORMATS[base]
    msgs = _messages(N, seed=7)
    log = tmp_path / f"cap.{base}"
    _write(log, msgs)
    if suffix.endswith(".gz"):
        packed = tmp_path / f"cap.{suffix}"
        packed.write_bytes(gzip.compress(log.read_bytes()))
        log = packed
    truth = hashlib.sha256(log.read_bytes()).hexdigest()

    regular = tmp_path / "regular.json"
    replay(str(log), None, str(regular), fmt=fmt)
    fifo_out = tmp_path / "fifo.json"
    _replay_fifo(tmp_path, log.read_bytes(), fmt, fifo_out)
    bash_out = tmp_path / "bash.json"
    _capture_bash_pipe(log, fmt, bash_out)

    want = _frames(regular)
    assert len(want["can_id"]) == N
    assert want["can_id"] == [m.arbitration_id for m in msgs]
    for out in (fifo_out, bash_out):
        assert _frames(out) == want, out.name
    head, line = _header(regular)
    assert head["source"]["sha256"] == truth
    assert line == line.rstrip()          # a regular file's header is written as before: no room kept
    for out in (fifo_out, bash_out):
        got, got_line = _header(out)
        assert got["source"]["sha256"] == truth, out.name
        assert got["source"]["format"] == fmt
        assert got_line == got_line.rstrip()   # the room kept for the digest is filled exactly


def test_truncated_blf_from_a_pipe_is_reported_as_from_the_file(tmp_path: Path) -> None:
    """The BLF cut check walks the bytes python-can's reader reads: a pipe is judged as the file."""
    msgs = _messages(12_000)
    whole = tmp_path / "whole.blf"
    _write(whole, msgs)
    cut = tmp_path / "cut.blf"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size * 2 // 3])
    a = replay(str(cut), None, str(tmp_path / "a.json"), fmt="blf")
    _capture_bash_pipe(cut, "blf", tmp_path / "b.json")
    b = orjson.loads((tmp_path / "b.json").read_bytes().rstrip().rsplit(b"\n", 1)[-1])
    assert a.stop_reason == b["stop_reason"] == "truncated"
    assert a.frames == b["frames"] > 0
    assert a.problems == b["problems"]


def test_piped_header_to_stdout_keeps_null_digest(tmp_path: Path) -> None:
    """`-o -` cannot be rewritten: the header's sha256 stays null (documented), the frames are all there."""
    log = tmp_path / "cap.asc"
    _write(log, _messages(300))
    proc = subprocess.run(["bash", "-c", 'exec "$0" capture -q --from-log <(cat "$1") --format asc -o -',
                           PIXART, str(log)], capture_output=True, timeout=TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.rstrip(b"\n").split(b"\n")
    assert orjson.loads(lines[0])["source"]["sha256"] is None
    assert orjson.loads(lines[-1])["frames"] == 300


_PEAK = ("import resource, sys\n"
         "from pixart_cli.cli import cli\n"
         "try:\n"
         "    cli.main(sys.argv[1:], prog_name='pixart')\n"
         "except SystemExit as exc:\n"
         "    code = exc.code\n"
         "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, code, file=sys.stderr)\n")


def _peak_kb(args: list[str]) -> tuple[int, int, str]:
    proc = subprocess.run([sys.executable, "-c", _PEAK, *args], capture_output=True, text=True,
                          timeout=TIMEOUT_S)
    *msg, last = proc.stderr.strip().split("\n")
    kb, code = last.split()
    return int(kb), int(code), "\n".join(msg)


def test_sparse_candump_log_is_refused_at_its_first_block(tmp_path: Path) -> None:
    """A 1 GiB sparse file given as a candump log: one line, exit 3, and no more memory than a
    small replay plus a few blocks (before: the buffer grew to 16 blocks, 178 MB peak, 3-8 s)."""
    sparse = tmp_path / "sparse.log"
    with open(sparse, "wb") as fh:
        fh.truncate(1 << 30)
    small = tmp_path / "small.log"
    _write(small, _messages(500))
    base_kb, code, _ = _peak_kb(["capture", "-q", "--from-log", str(small), "-o", str(tmp_path / "a.json")])
    assert code in (0, None)
    kb, code, msg = _peak_kb(["capture", "-q", "--from-log", str(sparse), "-o", str(tmp_path / "b.json")])
    assert code == EXIT_INVALID_INPUT
    assert msg.count("\n") == 0 and "byte 0x00 at offset 0" in msg and str(sparse) in msg, msg
    assert "Traceback" not in msg
    # 4 MiB blocks: a couple of them (the buffer, a parse) at most above the small replay
    assert kb - base_kb < 24 * 1024, (kb, base_kb)
    assert not (tmp_path / "b.json").exists()


def test_nul_after_the_first_block_is_a_malformed_line_not_a_refusal(tmp_path: Path) -> None:
    """Only the first block is checked: a NUL later in a good log is one malformed line, counted."""
    from pixart_cli.capture import candump

    good = b"(1700000000.000001) can0 068#0102030405060708\n"
    body = good * (candump.BLOCK_BYTES // len(good) + 10) + b"(17000\0\0.0) can0 068#00\n" + good
    log = tmp_path / "late.log"
    log.write_bytes(body)
    trailer = replay(str(log), None, str(tmp_path / "o.json"))
    assert trailer.malformed == 1
    assert trailer.frames == body.count(b"\n") - 1


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_zero_filled_pipe_without_suffix_is_refused_quickly(tmp_path: Path) -> None:
    """<(head -c 64M /dev/zero): the suffix sniff reads 4 KiB, not the whole 'line'; exit 3."""
    proc = subprocess.run(["bash", "-c", 'exec "$0" capture -q --from-log <(head -c 64M /dev/zero) -o "$1"',
                           PIXART, str(tmp_path / "o.json")], capture_output=True, text=True, timeout=TIMEOUT_S)
    assert proc.returncode == EXIT_INVALID_INPUT
    assert proc.stderr.strip().count("\n") == 0 and "Traceback" not in proc.stderr


def _wait_blocked_on_pipe(pid: int, timeout_s: float = 60.0) -> None:
    """Until the process's main thread sleeps in the kernel on the FIFO (its open waiting for a
    writer, or a read waiting for data), so that a signal then finds it blocked there."""
    import time

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            wchan = Path(f"/proc/{pid}/wchan").read_text()
        except OSError:
            wchan = ""
        if "pipe_read" in wchan or wchan.startswith(("wait_for_partner", "pipe_wait", "fifo_open")):
            time.sleep(0.2)   # settled (not a read between two lines)
            if Path(f"/proc/{pid}/wchan").read_text() == wchan:
                return
        time.sleep(0.05)
    raise AssertionError(f"pixart capture (pid {pid}) never blocked on the FIFO")


def _signal_blocked_replay(tmp_path: Path, args: list[str], head: bytes | None,
                           sigs: tuple[signal.Signals, ...]) -> tuple[int, str]:
    """`pixart capture --from-log <FIFO> ...` in a subprocess, the FIFO held open by this process
    with ``head`` written into it (None: no writer at all, the open blocks); the signals ``sigs``
    sent once it blocks on the FIFO (several: while it is stopped, so that all are pending at once)."""
    import time

    fifo = Path(args[args.index("--from-log") + 1])
    os.mkfifo(fifo)
    proc = subprocess.Popen([PIXART, "capture", *args], stderr=subprocess.PIPE)
    fd = None
    try:
        if head is not None:
            fd = os.open(fifo, os.O_RDWR)   # a writer that stays: the bus gone quiet
            os.write(fd, head)
        _wait_blocked_on_pipe(proc.pid)
        if len(sigs) > 1:
            proc.send_signal(signal.SIGSTOP)
        for sig in sigs:
            if len(sigs) > 1:   # to its main thread: pending for the thread Python runs handlers in
                _tgkill(proc.pid, sig)
            else:
                proc.send_signal(sig)
        if len(sigs) > 1:
            time.sleep(0.1)
            proc.send_signal(signal.SIGCONT)
        try:
            rc = proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
            raise AssertionError(f"the replay did not stop on {[s.name for s in sigs]}") from None
    finally:
        if fd is not None:
            os.close(fd)
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert proc.stderr is not None
    return rc, proc.stderr.read().decode()


def _tgkill(pid: int, sig: int) -> None:
    """``sig`` to the main thread of ``pid`` (tgkill): a signal sent to a stopped process (kill)
    may be taken by any of its threads on SIGCONT; one not taken by the main thread does not wake
    its blocking read, and Python runs its handlers only there."""
    _tgkill_thread(pid, pid, sig)


def _tgkill_thread(pid: int, tid: int, sig: int) -> None:
    """``sig`` to thread ``tid`` of process ``pid`` (the tgkill syscall)."""
    import ctypes
    import platform

    number = {"x86_64": 234, "aarch64": 131}.get(platform.machine())
    if number is None:
        pytest.skip(f"tgkill's syscall number on {platform.machine()} not known here")
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.syscall(number, pid, tid, int(sig)) != 0:
        raise OSError(ctypes.get_errno(), "tgkill")


ASC_HEAD = b"date Mon Dec 15 12:00:00.000 am 2025\nbase hex  timestamps absolute\n"


@pytest.mark.parametrize(("case", "suffix", "fmt", "head"), [
    ("first candump block, a line half written", "", "candump", b"(1765000000.0"),
    ("open() of a FIFO no one writes to", ".log", None, None),
    ("gzip sniff of a FIFO with no byte yet", ".log", None, b""),
    ("python-can's asc reader after the header", ".asc", None, ASC_HEAD),
])
def test_sigterm_while_a_quiet_fifo_is_read_stops_with_143(tmp_path: Path, case: str, suffix: str,
                                                           fmt: str | None, head: bytes | None) -> None:
    """A real SIGTERM to `pixart capture --from-log FIFO` blocked on the quiet FIFO before any
    frame (the candump reader's first block; the open; the 2-byte gzip sniff; a python-can text
    reader): one line 'interrupted by SIGTERM after 0 frames', exit 143, and the capture written
    with its trailer (stop_reason signal, 0 frames). (Before: the first case exited 1 with
    'internal error: StopNow', the others only set a flag and went on waiting.)"""
    from pixart_cli.formats.capture import read_capture

    out = tmp_path / "o.json"
    args = ["--from-log", str(tmp_path / f"h{suffix}"), "-o", str(out)] + (["--format", fmt] if fmt else [])
    rc, err = _signal_blocked_replay(tmp_path, args, head, (signal.SIGTERM,))
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 143, (case, err)
    assert len(lines) == 1 and "interrupted by SIGTERM after 0 frames" in lines[0], (case, err)
    status, _ = read_capture(out)
    assert status.complete and status.trailer is not None
    assert status.trailer.stop_reason == "signal" and status.trailer.frames == 0


def test_sigterm_while_the_format_of_a_fifo_is_sniffed_writes_nothing(tmp_path: Path) -> None:
    """No suffix, no --format: the format is sniffed from the FIFO's first line, which does not
    come; SIGTERM then stops at once, exit 143, one line, and no output (the format is unknown)."""
    out = tmp_path / "o.json"
    rc, err = _signal_blocked_replay(tmp_path, ["--from-log", str(tmp_path / "h"), "-o", str(out)],
                                     b"(1765000000.0", (signal.SIGTERM,))
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 143 and len(lines) == 1 and "interrupted by SIGTERM before the first line" in lines[0], err
    assert not out.exists() and not list(tmp_path.glob(".o.json.*"))


def test_a_second_signal_sigterm_exits_143(tmp_path: Path) -> None:
    """SIGINT then SIGTERM, both pending when the blocked replay resumes: the first asks for the
    stop, the second (SIGTERM) stops at once, with SIGTERM's exit code 143, not 130."""
    args = ["--from-log", str(tmp_path / "h.log"), "-o", str(tmp_path / "o.json")]
    rc, err = _signal_blocked_replay(tmp_path, args, b"(1765000000.0", (signal.SIGINT, signal.SIGTERM))
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 143 and len(lines) == 1 and "SIGTERM" in lines[0] and "Traceback" not in err, err
