"""Shared fixtures: the sample rig, a CLI runner that checks exit codes and output files."""

from __future__ import annotations

import os
import shutil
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
