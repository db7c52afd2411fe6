"""The nightly lock, history file, current pointer and config rules (no solve needed)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import orjson
import pytest

from pixart_cli import io
from pixart_cli.errors import InvalidInput, RuntimeFailure
from pixart_cli.models.nightly import HistoryLine, NightlyConfig
from pixart_cli.stages import nightly
from pixart_cli.stages.nightly import NightlyLock

HOLDER = textwrap.dedent("""
    import fcntl, os, sys, time, orjson, socket
    fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)
    age = float(sys.argv[2])
    os.pwrite(fd, orjson.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                                "started_unix": time.time() - age, "started_utc": "then"}), 0)
    print("locked", flush=True)
    time.sleep(60)
""")


def _holder(path: Path, age_s: float) -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(path), str(age_s)],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "locked"
    return proc


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_second_locker_is_refused_while_the_first_holds_it(tmp_path: Path) -> None:
    path = tmp_path / "nightly.lock"
    with NightlyLock(path, stale_after_s=3600) as first:
        info = orjson.loads(path.read_bytes())
        assert info["pid"] == os.getpid() and info["host"] == socket.gethostname()
        with pytest.raises(RuntimeFailure, match=f"holds the lock \\(pid {os.getpid()} "):
            NightlyLock(path, stale_after_s=3600).acquire()
        assert first.owned()
    assert path.read_bytes() == b""           # a clean release leaves no stale content
    with NightlyLock(path, stale_after_s=3600) as again:
        assert again.took_over is None


def test_waiting_locker_gets_the_lock_when_the_holder_ends(tmp_path: Path) -> None:
    path = tmp_path / "nightly.lock"
    holder = _holder(path, age_s=0)
    t0 = time.monotonic()
    try:
        with pytest.raises(RuntimeFailure, match=f"pid {holder.pid} on"):
            NightlyLock(path, stale_after_s=3600, wait_s=0.5).acquire()
        assert time.monotonic() - t0 >= 0.5
    finally:
        holder.kill()
        holder.wait()
    # the killed holder's flock is gone with it; its content is reported as a stale lock
    lock = NightlyLock(path, stale_after_s=3600, wait_s=5).acquire()
    assert lock.took_over is not None and lock.took_over["pid"] == holder.pid
    lock.release()


def test_lock_content_of_a_dead_run_is_taken_over(tmp_path: Path) -> None:
    path = tmp_path / "nightly.lock"
    pid = _dead_pid()
    path.write_bytes(orjson.dumps({"pid": pid, "host": socket.gethostname(),
                                   "started_unix": time.time(), "started_utc": "x"}))
    with NightlyLock(path, stale_after_s=3600) as lock:
        assert lock.took_over is not None and lock.took_over["pid"] == pid
        assert orjson.loads(path.read_bytes())["pid"] == os.getpid()


def test_a_lock_held_too_long_is_broken_and_its_holder_loses_it(tmp_path: Path) -> None:
    path = tmp_path / "nightly.lock"
    holder = _holder(path, age_s=1000)     # a hung run, alive but older than stale-after
    try:
        old_inode = path.stat().st_ino
        with NightlyLock(path, stale_after_s=100) as lock:
            assert lock.took_over is not None and lock.took_over["pid"] == holder.pid
            assert lock.owned() and path.stat().st_ino != old_inode
    finally:
        holder.kill()
        holder.wait()


def test_history_appends_lines_and_skips_a_torn_last_line(tmp_path: Path) -> None:
    path = tmp_path / "history.jsonl"
    for verdict, code in (("accepted", 0), ("rejected", 4)):
        nightly.append_history(path, HistoryLine(schema_version="pixart.nightly-history/1",
                                                 date="2026-01-01T00:00:00Z", verdict=verdict,
                                                 exit_code=code))
    with open(path, "ab") as fh:
        fh.write(b'{"schema_version": "pixart.nightly-hist')     # a writer killed mid-line
    lines = nightly.read_history(path)
    assert [h.verdict for h in lines] == ["accepted", "rejected"]


def test_current_switch_is_a_relative_symlink_replaced_in_place(tmp_path: Path) -> None:
    a, b = tmp_path / "runs" / "a", tmp_path / "runs" / "b"
    a.mkdir(parents=True)
    b.mkdir()
    nightly.switch_current(tmp_path, a)
    assert os.readlink(tmp_path / "current") == os.path.join("runs", "a")
    nightly.switch_current(tmp_path, b)
    assert nightly.current_run(tmp_path) == b.resolve()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["current", "runs"]   # no temp left


def test_newest_log_and_relative_paths(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    for i, name in enumerate(["b.log", "a.log", "c.txt"]):
        (logs / name).write_text("x")
        os.utime(logs / name, (1000 + i, 1000 + i))
    assert nightly.newest_log(logs, "*.log").name == "a.log"
    with pytest.raises(RuntimeFailure, match="no log matches"):
        nightly.newest_log(logs, "*.blf")
    assert nightly.resolve(tmp_path, "logs") == logs
    assert nightly.resolve(tmp_path, "/abs/x") == Path("/abs/x")


def test_config_needs_exactly_one_source(tmp_path: Path) -> None:
    base = {"schema_version": "pixart.nightly/1", "rig": "rig.json", "output": "out"}
    io.write_json(tmp_path / "a.json", {**base, "source": {}})
    with pytest.raises(InvalidInput, match="a.json: source: give exactly one of live or log_dir"):
        io.read_model(tmp_path / "a.json", NightlyConfig)
    live = {"live": {"interface": "virtual", "channel": "x", "duration_s": 60}, "log_dir": "logs"}
    with pytest.raises(ValueError):
        NightlyConfig.model_validate({**base, "source": live})
    cfg = NightlyConfig.model_validate({**base, "source": {"live": live["live"]}})
    assert cfg.source.live is not None and cfg.source.live.duration_s == 60


def _cfg(tmp_path: Path, source: dict, **over: object) -> Path:
    import shutil

    from tests.conftest import SAMPLES

    shutil.copy(SAMPLES / "rig.json", tmp_path / "rig.json")
    io.write_json(tmp_path / "nightly.json", {"schema_version": "pixart.nightly/1", "rig": "rig.json",
                                              "source": source, "output": "out", **over})
    return tmp_path / "nightly.json"


def test_a_run_that_cannot_start_exits_1_with_a_history_line(tmp_path: Path) -> None:
    from tests.conftest import run_cli

    (tmp_path / "logs").mkdir()
    cfg = _cfg(tmp_path, {"log_dir": "logs"})
    res = run_cli(["nightly", "--config", cfg], expect=1)
    assert "no log matches '*.log'" in res.output
    (line,) = nightly.read_history(tmp_path / "out" / "history.jsonl")
    assert line.verdict == "failed" and line.exit_code == 1 and "no log matches" in (line.reason or "")
    assert not (tmp_path / "out" / "current").exists()
    assert (tmp_path / "out" / line.run_dir / "nightly.json").is_file()  # type: ignore[operator]
    bad = _cfg(tmp_path, {"log_dir": "logs"}, export_formats=["json", "nope"])
    res = run_cli(["nightly", "--config", bad], expect=3)
    assert "export_formats[1]: unknown export format 'nope'" in res.output


def test_live_source_with_a_silent_bus_fails_to_run(tmp_path: Path) -> None:
    from tests.conftest import run_cli

    cfg = _cfg(tmp_path, {"live": {"interface": "virtual", "channel": f"nightly-{os.getpid()}",
                                   "duration_s": 0.3}})
    # no frame at all: the bus or the cameras are down, a failure to run rather than a poor night
    res = run_cli(["nightly", "--config", cfg], expect=1)
    assert "no frames of the rig's cameras" in res.output and ".partial" not in res.output
    (line,) = nightly.read_history(tmp_path / "out" / "history.jsonl")
    assert line.verdict == "failed" and line.source == f"virtual:nightly-{os.getpid()}"
    assert (tmp_path / "out" / line.run_dir / "raw.json").is_file()  # type: ignore[operator]
