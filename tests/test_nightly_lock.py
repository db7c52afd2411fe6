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
from pixart_cli.nightly import stage as nightly
from pixart_cli.nightly import store
from pixart_cli.nightly.store import NightlyLock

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


def test_history_appends_lines_and_skips_a_torn_last_line(tmp_path: Path,
                                                           caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "history.jsonl"
    for verdict, code in (("accepted", 0), ("rejected", 4)):
        store.append_history(path, HistoryLine(schema_version="pixart.nightly-history/1",
                                                 date="2026-01-01T00:00:00Z", verdict=verdict,
                                                 exit_code=code))
    with open(path, "ab") as fh:
        fh.write(b'{"schema_version": "pixart.nightly-hist')     # a writer killed mid-line
    with caplog.at_level("WARNING", logger="pixart_cli.io"):
        lines = store.read_history(path)
    assert [h.verdict for h in lines] == ["accepted", "rejected"]
    assert "line 3: torn last line" in caplog.text          # skipped, and said so
    # `pixart validate` reads it through the same function: valid, naming the torn line
    from tests.conftest import run_cli

    out = run_cli(["validate", str(path)]).output
    assert "valid JSON Lines, 2 lines of pixart.nightly-history/1; torn last line 3 ignored" in out


def test_history_damage_before_the_last_line_is_refused_with_its_line(tmp_path: Path) -> None:
    from tests.conftest import run_cli

    path = tmp_path / "history.jsonl"
    good = HistoryLine(schema_version="pixart.nightly-history/1", date="2026-01-01T00:00:00Z",
                       verdict="accepted", exit_code=0)
    store.append_history(path, good)
    with open(path, "ab") as fh:
        fh.write(b'{"schema_version": "pixart.nightly-hist\n')   # torn, but a line follows
    store.append_history(path, good)
    with pytest.raises(InvalidInput, match="history.jsonl: line 2: not valid JSON"):
        store.read_history(path)
    res = run_cli(["validate", str(path)], expect=3)
    assert "history.jsonl: line 2: not valid JSON" in res.output
    # a complete line that fails the model is no torn write either, even when it is the last one
    path.write_bytes(orjson.dumps(good.model_dump(mode="json")) + b"\n"
                     + orjson.dumps({**good.model_dump(mode="json"), "verdict": "maybe"}))
    with pytest.raises(InvalidInput, match="history.jsonl: line 2: verdict"):
        store.read_history(path)


def _report_raising(monkeypatch: pytest.MonkeyPatch, exc: Exception) -> None:
    from pixart_cli.report import stage as report

    def render(*args: object, **kwargs: object) -> str:
        raise exc

    monkeypatch.setattr(report, "render", render)


def test_a_report_that_cannot_be_made_is_a_warning(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                    caplog: pytest.LogCaptureFixture) -> None:
    cfg = NightlyConfig.model_validate({"schema_version": "pixart.nightly/1", "rig": "rig.json",
                                        "output": "out", "source": {"log_dir": "logs"}})
    _report_raising(monkeypatch, RuntimeFailure("result.json: no cameras to plot"))
    with caplog.at_level("WARNING", logger="pixart_cli.nightly.stage"):
        nightly._products(cfg, None, None, tmp_path)
    assert "report not written: result.json: no cameras to plot" in caplog.text
    assert not (tmp_path / "report.html").exists()
    _report_raising(monkeypatch, OSError(28, "No space left on device"))
    nightly._products(cfg, None, None, tmp_path)
    assert "No space left on device" in caplog.text


def test_a_bug_in_the_report_fails_the_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = NightlyConfig.model_validate({"schema_version": "pixart.nightly/1", "rig": "rig.json",
                                        "output": "out", "source": {"log_dir": "logs"}})
    _report_raising(monkeypatch, KeyError("cameras"))
    with pytest.raises(KeyError):     # not swallowed: run() turns it into a failed run, exit 1
        nightly._products(cfg, None, None, tmp_path)
    off = cfg.model_copy(update={"report": False})
    nightly._products(off, None, None, tmp_path)     # no report asked: render is never called


def test_current_switch_is_a_relative_symlink_replaced_in_place(tmp_path: Path) -> None:
    a, b = tmp_path / "runs" / "a", tmp_path / "runs" / "b"
    a.mkdir(parents=True)
    b.mkdir()
    store.switch_current(tmp_path, a)
    assert os.readlink(tmp_path / "current") == os.path.join("runs", "a")
    store.switch_current(tmp_path, b)
    assert store.current_run(tmp_path) == b.resolve()
    assert (tmp_path / store.CURRENT_FILE).read_text() == os.path.join("runs", "b") + "\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["current", "current.txt", "runs"]  # no temp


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
    res = run_cli(["nightly", "--config", str(cfg)], expect=1)
    assert "no log matches '*.log'" in res.output
    (line,) = store.read_history(tmp_path / "out" / "history.jsonl")
    assert line.verdict == "failed" and line.exit_code == 1 and "no log matches" in (line.reason or "")
    assert not (tmp_path / "out" / "current").exists()
    # nothing but the history line to keep: no run folder (partial or final) is left behind
    assert line.run_dir is None and list((tmp_path / "out" / "runs").iterdir()) == []
    bad = _cfg(tmp_path, {"log_dir": "logs"}, export_formats=["json", "nope"])
    res = run_cli(["nightly", "--config", str(bad)], expect=3)
    assert "export_formats[1]: unknown export format 'nope'" in res.output


def test_live_source_with_a_silent_bus_fails_to_run(tmp_path: Path) -> None:
    from tests.conftest import run_cli

    cfg = _cfg(tmp_path, {"live": {"interface": "virtual", "channel": f"nightly-{os.getpid()}",
                                   "duration_s": 0.3}})
    # no frame at all: the bus or the cameras are down, a failure to run rather than a poor night
    res = run_cli(["nightly", "--config", str(cfg)], expect=1)
    assert "no frames of the rig's cameras" in res.output and ".partial" not in res.output
    (line,) = store.read_history(tmp_path / "out" / "history.jsonl")
    assert line.verdict == "failed" and line.source == f"virtual:nightly-{os.getpid()}"
    run_dir = tmp_path / "out" / line.run_dir  # type: ignore[operator]
    assert (run_dir / "raw.json").is_file()     # a failed run with something to inspect keeps it
    assert store.read_history(tmp_path / "out" / "history.jsonl") == [
        io.read_model(run_dir / "run.json", HistoryLine)]
    assert not (run_dir / "nightly.json").exists()   # the run's line is run.json, not a config name


def test_help_documents_every_exit_code() -> None:
    from tests.conftest import run_cli

    text = " ".join(run_cli(["nightly", "--help"]).output.split())
    for code in ("0 accepted", "4 rejected", "1 failed to run", "3 invalid config"):
        assert code in text


def _fingerprint(path: Path) -> dict[str, object]:
    """The log's identity as the history must record it, computed independently with hashlib."""
    import hashlib

    st = path.stat()
    return {"sha256": hashlib.sha256(path.read_bytes()).hexdigest(), "size": st.st_size,
            "mtime_unix": st.st_mtime}


def _last_run(out: Path, log: Path, verdict: str = "accepted", date: str = "2026-01-01T03:15:00+00:00",
              **fp: object) -> None:
    """A history line of an earlier run that replayed ``log`` (as a real run would write it)."""
    src = {"path": str(log), **_fingerprint(log), **fp}
    src.setdefault("mtime_utc", "then")
    store.append_history(out / "history.jsonl", HistoryLine.model_validate(
        {"schema_version": "pixart.nightly-history/1", "date": date, "verdict": verdict,
         "exit_code": {"accepted": 0, "rejected": 4}[verdict], "source": str(log),
         "source_file": src}))


@pytest.mark.parametrize("case", ["same", "same_content_touched", "older", "last_rejected"])
def test_a_log_already_used_is_not_recalibrated_again(tmp_path: Path, case: str) -> None:
    from tests.conftest import run_cli

    logs = tmp_path / "logs"
    logs.mkdir()
    log = logs / "night.log"
    log.write_bytes(b"not a real log: a stale replay must never get as far as reading it\n")
    out = tmp_path / "out"
    out.mkdir()
    verdict = "rejected" if case == "last_rejected" else "accepted"
    if case == "older":     # the last run used a newer log than anything in the folder now
        _last_run(out, log, verdict, sha256="0" * 64, mtime_unix=log.stat().st_mtime + 3600)
    else:
        _last_run(out, log, verdict)
    if case == "same_content_touched":  # copied again by the logger's rsync: same bytes, new mtime
        os.utime(log, (time.time() + 60, time.time() + 60))
    cfg = _cfg(tmp_path, {"log_dir": "logs"})
    res = run_cli(["nightly", "--config", str(cfg), "--now", "2026-01-02T03:15:00Z"], expect=1)
    err = res.output.strip().splitlines()
    assert len(err) == 1 and f"no new log in {logs} since 2026-01-01T03:15:00+00:00 " \
        f"(newest: night.log)" in err[0]
    first, line = store.read_history(out / "history.jsonl")
    assert line.verdict == "failed" and line.exit_code == 1 and line.stale and not line.forced
    assert line.source_file is not None and line.source_file.sha256 == _fingerprint(log)["sha256"]
    assert line.run_dir is None and not any((out / "runs").glob("*")) and not any(
        (out / "runs").glob(".*"))
    assert not (out / "current").exists()
    # again the next night: still stale against the last run that used a log (not the stale line)
    run_cli(["nightly", "--config", str(cfg), "--now", "2026-01-03T03:15:00Z"], expect=1)
    assert [h.stale for h in store.read_history(out / "history.jsonl")] == [False, True, True]
    # --force replays it anyway (here it then fails reading the fake log: not a stale refusal)
    res = run_cli(["nightly", "--config", str(cfg), "--force"], expect=1)
    assert "no new log" not in res.output
    last = store.read_history(out / "history.jsonl")[-1]
    assert last.forced and not last.stale and last.source_file is not None


def test_a_new_log_is_not_stale(tmp_path: Path) -> None:
    from tests.conftest import run_cli

    logs = tmp_path / "logs"
    logs.mkdir()
    old = logs / "a.log"
    old.write_bytes(b"last night\n")
    os.utime(old, (time.time() - 86400, time.time() - 86400))
    out = tmp_path / "out"
    out.mkdir()
    _last_run(out, old)
    (logs / "b.log").write_bytes(b"tonight, not a real log either\n")
    res = run_cli(["nightly", "--config", str(_cfg(tmp_path, {"log_dir": "logs"}))], expect=1)
    assert "no new log" not in res.output        # it went on to replay b.log (and failed there)
    last = store.read_history(out / "history.jsonl")[-1]
    assert not last.stale and last.source_file is not None and last.source_file.path.endswith("b.log")


def test_partial_folders_of_killed_runs_are_removed_once_stale(tmp_path: Path) -> None:
    from tests.conftest import run_cli

    (tmp_path / "logs").mkdir()
    runs = tmp_path / "out" / "runs"
    old, fresh, done = runs / ".2026-01-01T031500Z.partial", runs / ".2026-01-02T031500Z.partial", \
        runs / "2025-12-01T031500Z"
    for folder in (old, fresh, done):
        folder.mkdir(parents=True)
        (folder / "raw.json").write_text("{}")
    then = time.time() - 7200             # older than the 1 h stale-after below
    for p in (old / "raw.json", old, done / "raw.json", done):
        os.utime(p, (then, then))
    cfg = _cfg(tmp_path, {"log_dir": "logs"}, lock_stale_after_s=3600)
    run_cli(["nightly", "--config", str(cfg)], expect=1)   # no log: fails, but it took the lock first
    assert sorted(p.name for p in runs.iterdir()) == [fresh.name, done.name]


def test_a_damaged_history_is_refused_unless_forced(tmp_path: Path) -> None:
    from tests.conftest import run_cli

    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "night.log").write_bytes(b"not a real log\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / "history.jsonl").write_bytes(b"{broken\n{}\n")   # not the last line: not a torn write
    cfg = _cfg(tmp_path, {"log_dir": "logs"})
    res = run_cli(["nightly", "--config", str(cfg)], expect=1)
    assert "history.jsonl: line 1: not valid JSON" in res.output
    res = run_cli(["nightly", "--config", str(cfg), "--force"], expect=1)   # then fails on the fake log
    assert "history.jsonl" not in res.output
