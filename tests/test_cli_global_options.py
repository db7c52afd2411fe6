"""-v / -vv / -q are accepted before and after the subcommand (issue 11 item 4): the README and
``solve --help`` tell users to add ``-v``, and they add it at the end of the line."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from pixart_cli.cli import COMMANDS
from tests.conftest import SAMPLES, run_cli


@pytest.fixture(scope="module")
def job(tmp_path_factory: pytest.TempPathFactory) -> Path:
    work = tmp_path_factory.mktemp("gopts")
    for src in [SAMPLES / "out" / "job.json", *(SAMPLES / "out").glob("job_data*.json")]:
        shutil.copy(src, work / src.name)
    return work / "job.json"


def _solve(job: Path, before: list[str], after: list[str]) -> str:
    out = job.parent / "r.json"
    res = run_cli([*before, "solve", job, "-o", out, "--max-rms", "1", *after])
    assert out.exists()
    return res.stderr


def test_verbose_after_the_subcommand_equals_before(job: Path) -> None:
    plain = _solve(job, [], [])
    before = _solve(job, ["-v"], [])
    after = _solve(job, [], ["-v"])
    assert plain.count("\n") == 1 and plain.startswith("solve: ")     # the one summary line
    # -v adds the visgeom-style summary, in both places alike (only the timings differ)
    assert after.count("\n") > plain.count("\n") + 3
    assert before.count("\n") == after.count("\n")
    def shape(text: str) -> list[str]:
        return [re.sub(r"[0-9.]+ s\b", "T s", line) for line in text.splitlines()]
    assert shape(before) == shape(after)


def test_quiet_after_the_subcommand(job: Path) -> None:
    """-q in either place silences the summary line (pixart validate: one line on stderr)."""
    assert run_cli(["validate", job]).stderr.strip().endswith("valid visgeom job")
    assert run_cli(["validate", job, "-q"]).stderr == ""
    assert run_cli(["-q", "validate", job]).stderr == ""
    assert run_cli(["-q", "validate", job, "-v"]).stderr == ""      # -q anywhere wins (cron)
    assert _solve(job, [], ["-q"]) == ""                             # and for a solve


def test_vv_counts_across_both_places(job: Path) -> None:
    """-v before and -v after add up to -vv (debug): the same lines as -vv after the subcommand."""
    split = _solve(job, ["-v"], ["-v"])
    both = _solve(job, [], ["-vv"])
    assert split.count("\n") == both.count("\n") > 3


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_subcommand_lists_the_global_options(name: str) -> None:
    text = run_cli([name, "--help"]).output
    assert "-v, --verbose" in text and "-q, --quiet" in text, name


@pytest.mark.parametrize("value", ["-1", "nan", "inf", "x"])
def test_outlier_sigma_rejects_bad_values(job: Path, value: str) -> None:
    """--outlier-sigma K: a number >= 0 (0 = off); anything else is a usage error (exit 2) naming
    the option, before any solving."""
    res = run_cli(["solve", job, "-o", job.parent / "bad.json", "--outlier-sigma", value], expect=2)
    assert "--outlier-sigma" in res.output and not (job.parent / "bad.json").exists()
