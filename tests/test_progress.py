"""Progress lines (pixart_cli.progress): shown on a terminal, never under -q, in a pipe or with
--no-progress; forced by --progress. The terminal is a real pty (the command runs as a subprocess
whose stderr is the pty's slave end), so isatty() is what a user's shell gives."""

from __future__ import annotations

import os
import pty
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from pixart_cli import progress
from tests.conftest import SAMPLES

_SCRIPT = Path(sys.executable).parent / "pixart"
PIXART = [str(_SCRIPT)] if _SCRIPT.exists() else [sys.executable, "-c", "from pixart_cli.cli import cli; cli()"]
BAR_START = b"\r\x1b[?25l"      # click's progress line: carriage return, cursor hidden


def _pty_run(args: list[str], cwd: Path, stdin_from: Path | None = None) -> tuple[int, bytes]:
    """Run ``pixart ARGS`` with stdout and stderr on a pty; (exit code, everything written).
    ``stdin_from``: that file's bytes on stdin through a pipe (a size the reader cannot know)."""
    master, slave = pty.openpty()
    env = dict(os.environ, COLUMNS="120")
    feeder = None
    stdin: Any = subprocess.DEVNULL
    if stdin_from is not None:
        feeder = subprocess.Popen(["cat", str(stdin_from)], stdout=subprocess.PIPE)
        stdin = feeder.stdout
    proc = subprocess.Popen([*PIXART, *args], stdin=stdin, stdout=slave, stderr=slave,
                            cwd=cwd, env=env, close_fds=True)
    if feeder is not None and feeder.stdout is not None:
        feeder.stdout.close()
    os.close(slave)
    out = b""
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:      # EIO: the child closed the pty
            break
        if not chunk:
            break
        out += chunk
    os.close(master)
    if feeder is not None:
        feeder.wait(timeout=300)
    return proc.wait(timeout=300), out


def _pipe_run(args: list[str], cwd: Path) -> tuple[int, bytes]:
    proc = subprocess.run([*PIXART, *args], stdin=subprocess.DEVNULL, capture_output=True, cwd=cwd,
                          timeout=300)
    return proc.returncode, proc.stderr


def _main_cwd() -> Path:
    return Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The sample capture (190 k frames) as raw.json: filter reads it in ~25 chunks."""
    out = tmp_path_factory.mktemp("progress") / "raw.json"
    code, err = _pipe_run(["capture", "--rig", str(SAMPLES / "rig.json"), "--from-log",
                           str(SAMPLES / "capture.log.gz"), "-o", str(out)], _main_cwd())
    assert code == 0, err
    return out


def _frames_and_percent(lines: list[bytes]) -> tuple[list[int], list[int]]:
    """The frame counts and percentages of a capture reader's progress lines
    (``filter  [###---]   14%  87381 frames, 27 s of capture``: a bar over the file's bytes)."""
    frames = [int(m.group(1)) for s in lines if (m := re.search(rb"(\d+)\s+frames", s))]
    pct = [int(m.group(1)) for s in lines if (m := re.search(rb"\]\s+(\d+)%", s))]
    return frames, pct


def _filter_args(raw: Path) -> list[str]:
    return ["filter", str(raw), "--rig", str(SAMPLES / "rig.json"), "-o", str(raw.parent / "blinks.json")]


def test_localize_on_a_terminal_shows_frames(raw: Path) -> None:
    args = ["localize", str(raw), "--calib", str(SAMPLES / "out" / "result.json"),
            "-o", str(raw.parent / "points.json")]
    code, out = _pty_run(args, _main_cwd())
    assert code == 0, out
    lines = [s for s in out.split(b"\r") if s.startswith(b"\x1b[?25llocalize")]
    assert lines, out
    counts, pct = _frames_and_percent(lines)
    assert len(counts) == len(pct) == len(lines), lines   # a bar over the file, frames as its status
    assert counts == sorted(counts) and counts[-1] > 100_000   # the sample's 190 k frames
    assert pct == sorted(pct) and pct[-1] == 100
    assert b"s of capture" in out


def _solve_args(tmp: Path) -> list[str]:
    return ["solve", str(SAMPLES / "out" / "job.json"), "-o", str(tmp / "result.json")]


def test_filter_on_a_terminal_shows_frames(raw: Path) -> None:
    code, out = _pty_run(_filter_args(raw), _main_cwd())
    assert code == 0, out
    lines = [s for s in out.split(b"\r") if s.startswith(b"\x1b[?25lfilter")]
    assert len(lines) >= 2, out           # it updates while it reads, not once at the end
    counts, pct = _frames_and_percent(lines)
    assert len(counts) == len(pct) == len(lines), lines   # percent of the file's bytes, frames after
    total = int(out.split(b" blinks from ")[1].split()[0])    # the summary line's frame count
    assert counts == sorted(counts) and counts[-1] == total   # every frame counted, never backwards
    assert pct == sorted(pct) and pct[0] < 100 and pct[-1] == 100
    assert b"s of capture" in out
    assert b"\x1b[?25h" in out            # cursor shown again


def test_capture_replay_on_a_terminal_shows_a_bar_over_the_log(tmp_path: Path) -> None:
    """A candump log replayed from a regular file: a bar over its bytes, percentages rising to
    100, the frames counted as its status, up to the summary line's count."""
    import gzip

    log = tmp_path / "capture.log"
    log.write_bytes(gzip.decompress((SAMPLES / "capture.log.gz").read_bytes()))
    code, out = _pty_run(["capture", "--rig", str(SAMPLES / "rig.json"), "--from-log", str(log),
                          "-o", str(tmp_path / "raw.json")], _main_cwd())
    assert code == 0, out
    lines = [s for s in out.split(b"\r") if s.startswith(b"\x1b[?25lcapture")]
    counts, pct = _frames_and_percent(lines)
    assert lines and len(counts) == len(pct) == len(lines), out
    assert pct == sorted(pct) and pct[-1] == 100
    m = re.search(rb"json: (\d+) frames from", out)     # the summary line's count
    assert m is not None, out
    assert counts == sorted(counts) and counts[-1] == int(m.group(1))


def test_filter_of_a_pipe_on_a_terminal_counts_frames_without_a_bar(raw: Path) -> None:
    """A capture on a pipe has no size to measure progress against: the frames and the capture
    time are counted, with no bar and no percentage."""
    args = ["filter", "-", "--rig", str(SAMPLES / "rig.json"), "-o", str(raw.parent / "blinks_pipe.json")]
    code, out = _pty_run(args, _main_cwd(), stdin_from=raw)
    assert code == 0, out
    lines = [s for s in out.split(b"\r") if s.startswith(b"\x1b[?25lfilter")]
    assert len(lines) >= 2, out
    counts, pct = _frames_and_percent(lines)
    assert counts and not pct and b"[" not in b"".join(lines).replace(b"\x1b[?25", b"")
    assert counts == sorted(counts) and b"s of capture" in out


@pytest.mark.slow
def test_solve_on_a_terminal_shows_iterations_and_cost(tmp_path: Path) -> None:
    code, out = _pty_run(_solve_args(tmp_path), _main_cwd())
    assert code in (0, 4), out
    lines = [s for s in out.split(b"\r") if s.startswith(b"\x1b[?25lsolve  ")]
    assert lines, out
    assert all(b"cost " in s for s in lines)
    assert any(b"decrease" in s for s in lines)
    assert any(b"step " in s and b"damping " in s for s in lines)   # the LM's own state too
    its = [int(s.split()[1]) for s in lines]
    assert its == sorted(its) and its[-1] >= 5
    assert b"solve: " in out              # the summary line follows on its own line


@pytest.mark.slow
@pytest.mark.parametrize("extra", [["-q"], ["--no-progress"]])
def test_quiet_or_no_progress_on_a_terminal_shows_none(raw: Path, tmp_path: Path, extra: list[str]) -> None:
    for args in (_filter_args(raw), _solve_args(tmp_path)):
        code, out = _pty_run([*args, *extra], _main_cwd())
        assert code in (0, 4), out
        assert BAR_START not in out and b"\r" not in out.replace(b"\r\n", b"\n")


@pytest.mark.slow
def test_pipe_shows_none_unless_forced(raw: Path, tmp_path: Path) -> None:
    code, err = _pipe_run(_filter_args(raw), _main_cwd())
    assert code == 0
    assert err.decode().splitlines()[-1].startswith("filter: ") and b"\r" not in err
    code, err = _pipe_run([*_solve_args(tmp_path), "--progress"], _main_cwd())
    assert code in (0, 4)
    assert b"solve\n" in err              # forced: click shows the label once where no terminal is
    assert b"\x1b" not in err             # and no terminal codes


def test_hidden_task_costs_nothing_and_passes_items_through() -> None:
    progress.configure(False)
    try:
        with progress.task("x", total=3) as t:
            assert not t.shown
            t.update(2, status="y")
        assert list(progress.iterate("x", iter(range(5)))) == list(range(5))
        assert not progress.current().shown
    finally:
        progress.configure(None)


def test_nested_tasks_name_the_outer_phase(capsys: pytest.CaptureFixture[str]) -> None:
    progress.configure(True)
    try:
        with progress.task("nightly", total=2, unit="phases") as n:
            n.update(1, status="filter")
            assert progress.current() is n
            for _ in progress.iterate("filter", range(3)):
                assert progress.current().label == "filter"
            assert progress.current() is n
        assert not progress.current().shown
    finally:
        progress.configure(None)
    err = capsys.readouterr().err
    assert "nightly 1/2 filter > filter" in err    # not a terminal: the labels, once each
