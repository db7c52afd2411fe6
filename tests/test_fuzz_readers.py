"""Fuzzing of every file reader (issue 12): valid sample files mutated by hypothesis (a value
replaced by another kind, NaN / Inf / huge numbers, a key removed, the bytes truncated or flipped)
and fed to the stage that reads them. No traceback and no ``internal error``; the exit code is
one of the documented ones (0, 3 invalid input, 4 gate); the input is not touched."""

from __future__ import annotations

import gzip
import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pixart_cli.cli import cli

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = ROOT / "samples"
OUT = SAMPLES / "out"
# PIXART_FUZZ_EXAMPLES=200 for a longer run (random, not derandomized)
N_EXAMPLES = int(os.environ.get("PIXART_FUZZ_EXAMPLES", "12"))
FUZZ = settings(max_examples=N_EXAMPLES, deadline=None, derandomize="PIXART_FUZZ_EXAMPLES" not in os.environ,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

ODD_VALUES = [None, True, -1, 0, 2 ** 70, 10 ** 400, 1e308, -1e308, 1e-320, "x", "", [], {}, [1e308] * 3,
              {"a": 1}, -0.0, "NaN"]


def _paths(obj: Any, prefix: tuple = ()) -> list[tuple]:
    """Every JSON path of ``obj`` (capped: the first entries of long lists only)."""
    out = [prefix]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:3]):
            out += _paths(v, (*prefix, i))
    return out


def _set(obj: Any, path: tuple, value: Any, delete: bool) -> Any:
    if not path:
        return value
    parent = obj
    for k in path[:-1]:
        parent = parent[k]
    if delete and isinstance(parent, dict):
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    return obj


@st.composite
def json_mutation(draw: st.DrawFn, original: bytes) -> bytes:
    """One mutation of a JSON document: a value replaced or a key removed, or the text cut or a
    byte changed (also NaN / Infinity tokens, which strict JSON refuses)."""
    kind = draw(st.sampled_from(["value", "value", "value", "delete", "truncate", "flip", "token"]))
    if kind in ("truncate", "flip"):
        at = draw(st.integers(0, max(len(original) - 1, 0)))
        if kind == "truncate":
            return original[:at]
        return original[:at] + bytes([draw(st.integers(0, 255))]) + original[at + 1:]
    doc = json.loads(original)
    paths = _paths(doc)
    path = draw(st.sampled_from(paths))
    if kind == "token":
        text = json.dumps(_set(doc, path, "@@TOKEN@@", False))
        return text.replace('"@@TOKEN@@"', draw(st.sampled_from(["NaN", "Infinity", "-Infinity", "1e999"]))).encode()
    value = draw(st.sampled_from(ODD_VALUES))
    return json.dumps(_set(doc, path, value, kind == "delete")).encode()


def _run(args: list[str], inputs: list[Path]) -> int:
    before = {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in inputs}
    res = CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=True)
    text = res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), (args, repr(res.exception))
    assert "Traceback" not in text and "internal error" not in text, (args, text[-2000:])
    assert res.exit_code in (0, 3, 4), (args, res.exit_code, text[-2000:])
    if res.exit_code == 3:   # one line naming the problem
        errors = [ln for ln in text.splitlines() if ": error: " in ln]
        assert len(errors) == 1, text[-2000:]
    for p, digest in before.items():
        assert hashlib.sha256(p.read_bytes()).hexdigest() == digest, f"{p} was changed"
    return res.exit_code


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("fuzz")
    for name in ("sets.json", "blinks.json", "result.json"):
        shutil.copy(OUT / name, d / name)
    for p in OUT.glob("job*.json"):   # the job and every data file it names
        shutil.copy(p, d / p.name)
    shutil.copy(SAMPLES / "rig.json", d / "rig.json")
    with gzip.open(SAMPLES / "capture.log.gz", "rt") as fh:
        lines = [next(fh) for _ in range(3000)]
    (d / "capture.log").write_text("".join(lines))
    return d


def _case(work: Path, name: str, data: bytes) -> Path:
    case = work / "case"
    if case.exists():
        shutil.rmtree(case)
    case.mkdir()
    p = case / name
    p.write_bytes(data)
    return p


@pytest.mark.parametrize("name", ["rig.json", "sets.json", "blinks.json", "result.json"])
def test_validate_any_mutated_file(work: Path, name: str) -> None:
    original = (work / name).read_bytes()

    @FUZZ
    @given(json_mutation(original))
    def check(data: bytes) -> None:
        p = _case(work, name, data)
        _run(["validate", p], [p])

    check()


def test_job_reads_mutated_rig_and_sets(work: Path) -> None:
    rig, sets = (work / "rig.json").read_bytes(), (work / "sets.json").read_bytes()

    @FUZZ
    @given(st.sampled_from(["rig", "sets"]), st.data())
    def check(which: str, data: st.DataObject) -> None:
        mutated = data.draw(json_mutation(rig if which == "rig" else sets))
        p = _case(work, f"{which}.json", mutated)
        rp = p if which == "rig" else work / "rig.json"
        sp = p if which == "sets" else work / "sets.json"
        _run(["job", "--rig", rp, sp, "-o", p.parent / "job.json"], [rp, sp])

    check()


def test_merge_reads_mutated_blinks(work: Path) -> None:
    blinks = (work / "blinks.json").read_bytes()

    @FUZZ
    @given(json_mutation(blinks))
    def check(data: bytes) -> None:
        p = _case(work, "blinks.json", data)
        _run(["merge", "--rig", work / "rig.json", p, "-o", p.parent / "sets.json"], [p])

    check()


def test_capture_reads_mutated_candump(work: Path) -> None:
    log = (work / "capture.log").read_bytes()

    @FUZZ
    @given(st.integers(0, len(log) - 1), st.sampled_from(["truncate", "flip", "line"]),
           st.binary(min_size=1, max_size=40))
    def check(at: int, how: str, junk: bytes) -> None:
        if how == "truncate":
            data = log[:at]
        elif how == "flip":
            data = log[:at] + junk[:1] + log[at + 1:]
        else:
            data = log[:at] + b"\n" + junk + b"\n" + log[at:]
        p = _case(work, "capture.log", data)
        _run(["capture", "--rig", work / "rig.json", "--from-log", p, "-o", p.parent / "raw.jsonl"], [p])

    check()


@pytest.mark.slow
def test_solve_reads_mutated_job_and_data(work: Path) -> None:
    job, data_file = (work / "job.json").read_bytes(), (work / "job_data.json").read_bytes()

    @settings(max_examples=10, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
    @given(st.sampled_from(["job", "data"]), st.data())
    def check(which: str, data: st.DataObject) -> None:
        case = work / "case"
        if case.exists():
            shutil.rmtree(case)
        case.mkdir()
        for p in work.glob("job_data*.json"):
            shutil.copy(p, case / p.name)
        (case / "job.json").write_bytes(job if which == "data" else data.draw(json_mutation(job)))
        (case / "job_data.json").write_bytes(data_file if which == "job" else data.draw(json_mutation(data_file)))
        _run(["solve", case / "job.json", "-o", case / "result.json"], [case / "job.json", case / "job_data.json"])

    check()


@pytest.mark.slow
def test_report_reads_mutated_result(work: Path) -> None:
    result = (work / "result.json").read_bytes()

    @settings(max_examples=6, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
    @given(json_mutation(result))
    def check(data: bytes) -> None:
        p = _case(work, "result.json", data)
        _run(["report", p, "-o", p.parent / "report.html"], [p])

    check()
