"""Output rules of docs/contracts.md ("Writes") that the writer fault tests do not reach: a solve's
residuals streamed inline, user files inside a multi-format export's sub-folders, signals during a
set's renames with another thread alive, and the replace_dir fallback without RENAME_EXCHANGE."""

from __future__ import annotations

import errno
import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from pixart_cli.commands import solve as solve_cmd
from pixart_cli.errors import RuntimeFailure
from pixart_cli.formats import output
from tests.conftest import SAMPLES, read_in_background, run_cli


def test_solve_into_a_fifo_keeps_many_residuals_inline(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # the sample job has 567 residual rows; a threshold of 10 makes them "many" (> INLINE_RESIDUALS)
    monkeypatch.setattr(solve_cmd, "INLINE_RESIDUALS", 10)
    fifo = tmp_path / "out.fifo"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = read_in_background(fifo, got)
    run_cli(["solve", SAMPLES / "out" / "job.json", "-o", fifo])
    reader.join(30)
    result = json.loads(got[0])
    assert result["residuals_file"] is None and len(result["residuals"]) > 10
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.fifo"]   # no out_residuals.json beside it
    assert fifo.is_fifo()


def test_solve_into_a_file_still_puts_many_residuals_beside_it(tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    inline = tmp_path / "inline.json"
    run_cli(["solve", SAMPLES / "out" / "job.json", "-o", inline])
    monkeypatch.setattr(solve_cmd, "INLINE_RESIDUALS", 10)
    out = tmp_path / "r.json"
    run_cli(["solve", SAMPLES / "out" / "job.json", "-o", out])
    result = json.loads(out.read_text())
    assert result["residuals_file"] == "r_residuals.json" and not result["residuals"]
    side = json.loads((tmp_path / "r_residuals.json").read_text())
    assert len(side) > 10
    assert side == json.loads(inline.read_text())["residuals"]   # the same rows as inline


class Stopped(Exception):
    """What the test's SIGTERM handler raises (as the CLI's Terminated does)."""


def _sigterm_at(mark: Path) -> threading.Thread:
    """A thread (not started) that sends this process SIGTERM once the write hook's ``mark``
    file appears (the hook then sleeps inside the window under test)."""
    def kill_at_mark() -> None:
        for _ in range(1000):
            if mark.exists():
                os.kill(os.getpid(), signal.SIGTERM)
                return
            time.sleep(0.01)
    return threading.Thread(target=kill_at_mark, daemon=True)


def _raise_stopped(signum: int, frame: object) -> None:
    raise Stopped(signum)


def test_sigterm_during_a_sets_renames_with_another_thread_alive(tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    a, b, mark = tmp_path / "a_data.json", tmp_path / "a.json", tmp_path / "mark"
    a.write_bytes(b"old-a")
    b.write_bytes(b"old-b")
    # sleep after the first rename, before the second; the killer thread signals in that window
    monkeypatch.setenv(output.HOOK_ENV, "rename:1")
    monkeypatch.setenv(output.HOOK_ENV + "_MARK", str(mark))
    idle = threading.Event()
    idler = threading.Thread(target=idle.wait, daemon=True)   # a live thread the kernel may pick
    idler.start()

    killer = _sigterm_at(mark)
    old = signal.signal(signal.SIGTERM, _raise_stopped)
    try:
        killer.start()
        with pytest.raises(Stopped):   # the command still stops ...
            output.write_set([(a, b"new-a"), (b, b"new-b")])
    finally:
        signal.signal(signal.SIGTERM, old)
        idle.set()
    assert mark.read_text() == "rename"
    # ... with the whole new set in place: no mix of new data files and the old job
    assert (a.read_bytes(), b.read_bytes()) == (b"new-a", b"new-b")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "a_data.json", "mark"]
    assert signal.getsignal(signal.SIGTERM) is old


def test_multi_format_export_keeps_user_files_in_the_format_folders(tmp_path: Path) -> None:
    out = tmp_path / "calib"
    args = ["export", SAMPLES / "out" / "result.json", "-f", "ros", "-f", "opencv", "-o", out]
    run_cli(args)
    written = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert any(w.startswith("ros/") for w in written) and any(w.startswith("opencv/") for w in written)
    (out / "ros" / "user.txt").write_text("mine\n")
    (out / "opencv" / "notes").mkdir()
    (out / "opencv" / "notes" / "n.txt").write_text("deep\n")
    (out / "top.txt").write_text("top\n")
    run_cli(args)
    assert (out / "ros" / "user.txt").read_text() == "mine\n"
    assert (out / "opencv" / "notes" / "n.txt").read_text() == "deep\n"
    assert (out / "top.txt").read_text() == "top\n"
    # the export's own files are written again, and nothing else is left beside the folder
    assert {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()} == {
        *written, "ros/user.txt", "opencv/notes/n.txt", "top.txt"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calib"]


def _old_folder(tmp_path: Path) -> Path:
    real = tmp_path / "out"
    real.mkdir()
    (real / "a.txt").write_text("old\n")
    (real / "user.txt").write_text("user\n")
    return real


def _fill(folder: Path) -> str:
    (folder / "a.txt").write_text("new\n")
    return "filled"


def test_replace_dir_without_exchange_puts_the_old_folder_back_when_the_second_rename_fails(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = _old_folder(tmp_path)
    # the platform capability (renameat2 RENAME_EXCHANGE, absent on NFS) is what is patched out
    monkeypatch.setattr(output, "_exchange", lambda a, b: False)
    rename = os.rename

    def failing_rename(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> None:
        if Path(dst) == real and str(src).endswith(".tmp"):   # the new folder taking the name
            raise OSError(errno.EIO, "Input/output error", str(dst))
        rename(src, dst)
    monkeypatch.setattr(os, "rename", failing_rename)
    with pytest.raises(RuntimeFailure, match=r"out: cannot write: Input/output error"):
        output.replace_dir(real, _fill)
    assert (real / "a.txt").read_text() == "old\n" and (real / "user.txt").read_text() == "user\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]   # no .out.*.tmp(.old) left


def test_replace_dir_without_exchange_holds_sigterm_between_the_renames(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real, mark = _old_folder(tmp_path), tmp_path / "mark"
    monkeypatch.setattr(output, "_exchange", lambda a, b: False)
    monkeypatch.setenv(output.HOOK_ENV, "swap:1")
    monkeypatch.setenv(output.HOOK_ENV + "_MARK", str(mark))

    killer = _sigterm_at(mark)
    old = signal.signal(signal.SIGTERM, _raise_stopped)
    try:
        killer.start()
        with pytest.raises(Stopped):
            output.replace_dir(real, _fill)
    finally:
        signal.signal(signal.SIGTERM, old)
    assert mark.read_text() == "swap"
    # the target is there, the new folder with the user's file carried over
    assert (real / "a.txt").read_text() == "new\n" and (real / "user.txt").read_text() == "user\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mark", "out"]


def test_ctrl_c_taken_by_another_thread_still_stops_a_paused_writer(tmp_path: Path) -> None:
    """The kernel may hand a process-directed SIGINT to any thread (OpenBLAS starts workers); that
    does not wake the main thread's sleep, and Python runs handlers only in the main thread. The
    writers' test-hook pause must still end on it within a fraction of a second (it used to sleep
    its whole 120 s: a rare hang of the fault tests under CI)."""
    import subprocess
    import sys

    from tests.test_capture_pipes import _tgkill_thread

    mark = tmp_path / "mark"
    out = tmp_path / "points.json"
    env = dict(os.environ, PIXART_WRITE_HOOK="data:120", PIXART_WRITE_HOOK_MARK=str(mark),
               OPENBLAS_NUM_THREADS="4")
    proc = subprocess.Popen([str(Path(sys.executable).parent / "pixart"), "-q", "localize",
                             str(SAMPLES / "out" / "blinks.json"), "--calib",
                             str(SAMPLES / "out" / "result.json"), "-o", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    try:
        deadline = time.monotonic() + 120
        while not mark.exists():
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()  # type: ignore[union-attr]
            time.sleep(0.01)
        others = [int(t) for t in os.listdir(f"/proc/{proc.pid}/task") if int(t) != proc.pid]
        assert others, "no second thread to take the signal (OpenBLAS workers expected)"
        _tgkill_thread(proc.pid, others[0], signal.SIGINT)
        rc = proc.wait(20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 130, proc.stderr.read()  # type: ignore[union-attr]
    assert not out.exists() and not list(tmp_path.glob(".*.tmp"))
