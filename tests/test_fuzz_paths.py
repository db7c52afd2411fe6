"""The High findings of issue 12's fuzzing about paths: an output equal to an input (same path,
another spelling of it, or a hard link) is refused with exit 3 and the input is untouched; paths
found inside files resolve inside that file's folder only, regular files only."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import pytest

from pixart_cli import io
from pixart_cli.errors import InvalidInput
from tests.conftest import run_cli

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "samples" / "out"
RIG = ROOT / "samples" / "rig.json"


def _digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.fixture
def files(tmp_path: Path) -> Path:
    for p in [*OUT.glob("*.json"), RIG]:
        shutil.copy(p, tmp_path / p.name)
    return tmp_path


# (command with {IN} for the input that is also given as -o)
CASES = {
    "merge": ["merge", "--rig", "rig.json", "{IN}"],
    "job": ["job", "--rig", "rig.json", "{IN}"],
    "solve": ["solve", "{IN}"],
    "report": ["report", "{IN}"],
    "localize": ["localize", "blinks.json", "--calib", "{IN}"],
    "dbc": ["dbc", "--rig", "{IN}"],
}
INPUT = {"merge": "blinks.json", "job": "sets.json", "solve": "job.json", "report": "result.json",
         "localize": "result.json", "dbc": "rig.json"}


@pytest.mark.parametrize("stage", sorted(CASES))
@pytest.mark.parametrize("spelling", ["same", "dotted", "hardlink"])
def test_output_equal_to_an_input_is_refused(files: Path, stage: str, spelling: str) -> None:
    src = files / INPUT[stage]
    before = _digest(src)
    if spelling == "same":
        out = src
    elif spelling == "dotted":
        (files / "sub").mkdir()
        out = files / "sub" / ".." / src.name
    else:
        out = files / ("link_" + src.name)
        os.link(src, out)
    args = [str(a).replace("{IN}", str(src)) if "{IN}" in str(a) else
            (str(files / a) if (files / a).exists() else a) for a in CASES[stage]]
    res = run_cli([*args, "-o", out], expect=3)
    errors = [ln for ln in res.output.splitlines() if ": error: " in ln]
    assert len(errors) == 1 and "also the input" in errors[0]
    assert _digest(src) == before


def test_capture_and_filter_refuse_their_input_as_output(tmp_path: Path) -> None:
    log = tmp_path / "x.log"
    log.write_text("(1.0) can0 064#0001000200030004\n")
    before = _digest(log)
    run_cli(["capture", "--rig", RIG, "--from-log", log, "-o", log], expect=3)
    assert _digest(log) == before
    run_cli(["capture", "--rig", RIG, "--from-log", log, "-o", tmp_path / "raw.jsonl"])
    raw = tmp_path / "raw.jsonl"
    before = _digest(raw)
    run_cli(["filter", "--rig", RIG, raw, "-o", raw], expect=3)
    assert _digest(raw) == before


@pytest.mark.parametrize("ref", ["../outside.json", "/dev/zero", "sub/../../outside.json", "link.json", "fifo"])
def test_job_data_file_stays_in_the_job_folder(tmp_path: Path, ref: str) -> None:
    job_dir = tmp_path / "job"
    job_dir.mkdir()
    shutil.copy(OUT / "job_data.json", tmp_path / "outside.json")
    (job_dir / "link.json").symlink_to(tmp_path / "outside.json")
    os.mkfifo(job_dir / "fifo")
    job = json.loads((OUT / "job.json").read_text())
    for b in job["data"]:
        b["data_file"] = ref
    (job_dir / "job.json").write_text(json.dumps(job))
    res = run_cli(["solve", job_dir / "job.json", "-o", tmp_path / "r.json"], expect=3)
    assert "outside" in res.output or "not a regular file" in res.output


def test_referenced_file_rules(tmp_path: Path) -> None:
    (tmp_path / "a.json").write_text("[]")
    (tmp_path / "big.json").write_bytes(b" " * 2000)
    assert io.referenced_file("a.json", tmp_path, "x") == (tmp_path / "a.json").resolve()
    for ref, why in [("../a.json", "outside"), ("/etc/hostname", "absolute"), ("nope.json", "no such file"),
                     (".", "not a regular file")]:
        with pytest.raises(InvalidInput, match=why):
            io.referenced_file(ref, tmp_path, "x")
    with pytest.raises(InvalidInput, match="more than"):
        io.referenced_file("big.json", tmp_path, "x", max_bytes=1000)


@pytest.mark.parametrize("name", ["../../etc/hostname", "/etc/passwd", "..", "a/b.json"])
def test_result_residuals_file_must_be_a_bare_name(tmp_path: Path, name: str) -> None:
    res = json.loads((OUT / "result.json").read_text())
    res["residuals_file"] = name
    p = tmp_path / "result.json"
    p.write_text(json.dumps(res))
    out = run_cli(["validate", p], expect=3)
    assert "residuals_file" in out.output and "bare file name" in out.output
    run_cli(["export", p, "-f", "json", "-o", tmp_path / "exp"], expect=3)
    run_cli(["report", p, "-o", tmp_path / "r.html"], expect=3)
