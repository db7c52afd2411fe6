"""Shared fixtures: the sample rig, a CLI runner that checks exit codes and output files."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import orjson
import pytest
from click.testing import CliRunner, Result

from pixart_cli.cli import cli

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = ROOT / "samples"
SHARED = ROOT.parent / "shared"


@pytest.fixture
def sample_rig_path(tmp_path: Path) -> Path:
    """A copy of samples/rig.json in a temporary folder."""
    dst = tmp_path / "rig.json"
    shutil.copy(SAMPLES / "rig.json", dst)
    return dst


@pytest.fixture
def sample_rig_dict() -> dict[str, Any]:
    data: dict[str, Any] = orjson.loads((SAMPLES / "rig.json").read_bytes())
    return data


def plan_rig() -> Any:
    """The sample rig with the board at 0.45 m and planned at 0.45 and 0.9 m (the plan tests' rig)."""
    from pixart_cli import io
    from pixart_cli.models.rig import Rig

    r = io.read_model(SAMPLES / "rig.json", Rig)
    r.board.height_m = 0.45
    r.board.heights_m = [0.45, 0.9]
    return r


def run_cli(args: list[str], expect: int = 0, input: str | bytes | None = None) -> Result:
    """Invoke ``pixart ARGS`` in-process; assert the exit code; return click's result."""
    runner = CliRunner()
    result = runner.invoke(cli, [str(a) for a in args], input=input, catch_exceptions=False)
    assert result.exit_code == expect, (
        f"pixart {' '.join(map(str, args))}: exit {result.exit_code}, expected {expect}\n"
        f"output: {result.output}\nstderr: {getattr(result, 'stderr', '')}"
    )
    return result


@pytest.fixture
def pixart():
    """The run_cli helper as a fixture."""
    return run_cli


# A skip whose reason starts with this is allowed under CI: the test needs something of the machine
# (root to mount a tmpfs or make a device node, a CPU slow enough to be interrupted mid-write) that a
# fresh CI machine may not give; every such test has a sibling that always runs (RLIMIT_FSIZE for a
# full disk, /dev/full, a private FIFO).
def read_in_background(path: Path, into: list[bytes]) -> threading.Thread:
    """Open ``path`` (a FIFO the command under test writes into) in a thread and append all it
    reads to ``into``; join the returned thread once the command ended."""
    def read() -> None:
        with open(path, "rb") as fh:
            into.append(fh.read())
    t = threading.Thread(target=read, daemon=True)
    t.start()
    return t


def run_killed(argv: list[str], sig: signal.Signals, when: Callable[[], bool], *,
               env: dict[str, str] | None = None, timeout: float = 300, after: float = 60
               ) -> tuple[int, str]:
    """Start ``argv``, send ``sig`` as soon as ``when()`` holds (polled every 5 ms, at most
    ``timeout`` s; the command must not end before), wait ``after`` s for it to end; (exit code,
    stderr)."""
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, **(env or {})})
    try:
        deadline = time.monotonic() + timeout
        while not when():
            assert proc.poll() is None, f"ended before the moment: {proc.returncode}: {proc.stderr.read()}"  # type: ignore[union-attr]
            assert time.monotonic() < deadline, "the moment never came"
            time.sleep(0.005)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=after)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, err


ENVIRONMENT_SKIP = "not possible on this machine: "


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]):  # type: ignore[no-untyped-def]
    """Under CI (PIXART_NO_SKIP=1, set by .ci/run) a skipped test fails: the consumer parsers, the
    browser and mrcal are installed there, so a skip would hide a test that did not run."""
    outcome = yield
    report = outcome.get_result()
    if report.skipped and os.environ.get("PIXART_NO_SKIP") == "1" and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        if ENVIRONMENT_SKIP in reason:   # what the machine cannot give (mount, mknod, a slow enough
            return                       # CPU to interrupt), not a missing package: stays a skip
        report.outcome = "failed"
        report.longrepr = f"skipped under PIXART_NO_SKIP=1 (CI must run every test): {reason}"
