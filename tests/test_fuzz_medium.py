"""Medium and low findings of issue 12's own fuzzing, one test each: broken gzip inputs, a torn
history line, absurd numbers, directory inputs, numpy warnings, ``-o -`` summaries, equal
timestamps in localize. Each one failed before its fix."""

from __future__ import annotations

import gzip
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from pixart_cli.cli import cli

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = ROOT / "samples"
OUT = SAMPLES / "out"


def _invoke(args: list[object]):  # type: ignore[no-untyped-def]
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=True)


def _one_line_error(res, exit_code: int, *words: str) -> str:  # type: ignore[no-untyped-def]
    text = res.output
    assert res.exit_code == exit_code, (res.exit_code, text[-2000:], repr(res.exception))
    assert "Traceback" not in text and "internal error" not in text and "Usage:" not in text, text[-2000:]
    errors = [ln for ln in text.splitlines() if ": error: " in ln]
    assert len(errors) == 1, text[-2000:]
    for w in words:
        assert w in errors[0], errors[0]
    return errors[0]


@pytest.fixture(scope="module")
def raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The sample night's capture (raw.json)."""
    d = tmp_path_factory.mktemp("medium")
    path = d / "raw.json"
    res = _invoke(["capture", "--from-log", SAMPLES / "capture.log.gz", "--rig", SAMPLES / "rig.json",
                   "-o", path])
    assert res.exit_code == 0, res.output
    return path


# 1. broken gzip ------------------------------------------------------------------------------

def _gz_truncated(src: Path, dst: Path, keep: int = 4000) -> Path:
    dst.write_bytes(gzip.compress(src.read_bytes())[:keep])
    return dst


def _gz_corrupt(src: Path, dst: Path) -> Path:
    data = bytearray(gzip.compress(src.read_bytes()[:300_000], compresslevel=9))
    for i in range(1000, 1010):   # inside the deflate stream: an invalid code or distance
        data[i] ^= 0x5A
    dst.write_bytes(bytes(data))
    return dst


@pytest.mark.parametrize("broken", [_gz_truncated, _gz_corrupt])
@pytest.mark.parametrize("stage", ["filter", "localize", "validate"])
def test_broken_gzip_capture_is_invalid_input(raw: Path, tmp_path: Path, stage: str, broken) -> None:  # type: ignore[no-untyped-def]
    bad = broken(raw, tmp_path / "raw.json.gz")
    args: list[object] = {
        "filter": ["filter", bad, "--rig", SAMPLES / "rig.json", "-o", tmp_path / "b.json"],
        "localize": ["localize", bad, "--calib", OUT / "result.json", "-o", tmp_path / "p.json"],
        "validate": ["validate", bad],
    }[stage]
    _one_line_error(_invoke(args), 3, "raw.json.gz", "gzip")


@pytest.mark.parametrize("broken", [_gz_truncated, _gz_corrupt])
def test_broken_gzip_json_is_invalid_input(tmp_path: Path, broken) -> None:  # type: ignore[no-untyped-def]
    src = tmp_path / "blinks.json"
    shutil.copy(OUT / "blinks.json", src)
    bad = broken(src, tmp_path / "blinks.json.gz", keep=300) if broken is _gz_truncated else broken(src, tmp_path / "blinks.json.gz")
    res = _invoke(["merge", bad, "--rig", SAMPLES / "rig.json", "-o", tmp_path / "sets.json"])
    _one_line_error(res, 3, "blinks.json.gz")


# 2. a torn last line of history.jsonl ---------------------------------------------------------

def _history_line(day: int):  # type: ignore[no-untyped-def]
    from pixart_cli.models.nightly import HistoryLine
    return HistoryLine(schema_version="pixart.nightly-history/1", date=f"2026-01-{day:02d}T03:00:00+00:00",
                       verdict="accepted", exit_code=0, run_dir=f"runs/night{day}", rms_px=0.2)


def test_torn_history_line_does_not_poison_later_nights(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    from pixart_cli.nightly import store
    path = tmp_path / store.HISTORY
    store.append_history(path, _history_line(1))
    store.append_history(path, _history_line(2))
    whole = path.read_bytes()
    path.write_bytes(whole[:-25])              # night 2's writer killed mid-line
    assert [h.run_dir for h in store.read_history(path)] == ["runs/night1"]
    store.append_history(path, _history_line(3))
    store.append_history(path, _history_line(4))
    assert [h.run_dir for h in store.read_history(path)] == ["runs/night1", "runs/night3", "runs/night4"]
    assert any("torn last line" in r.getMessage() for r in caplog.records)


def test_whole_history_line_without_newline_is_kept(tmp_path: Path) -> None:
    from pixart_cli.nightly import store
    path = tmp_path / store.HISTORY
    store.append_history(path, _history_line(1))
    path.write_bytes(path.read_bytes().rstrip(b"\n"))   # e.g. edited by hand
    store.append_history(path, _history_line(2))
    assert [h.run_dir for h in store.read_history(path)] == ["runs/night1", "runs/night2"]


# 3. absurd numbers: a lock file's pid ------------------------------------------------------------

HOLDER = """
import fcntl, os, sys, time
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT)
fcntl.flock(fd, fcntl.LOCK_EX)
os.pwrite(fd, sys.argv[2].encode(), 0)
print("locked", flush=True)
time.sleep(60)
"""


@pytest.mark.parametrize("content", ['{"pid": "abc", "host": "h", "started_unix": "soon"}',
                                     '{"pid": 1e400, "started_unix": [1]}',
                                     '{"pid": 99999999999999999999999999, "started_unix": 1e308}'])
def test_lock_with_non_numeric_pid_is_a_clear_refusal(tmp_path: Path, content: str) -> None:
    import subprocess
    import sys

    from pixart_cli.errors import RuntimeFailure
    from pixart_cli.nightly.store import NightlyLock
    path = tmp_path / "nightly.lock"
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(path), content], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "locked"
        with pytest.raises(RuntimeFailure, match="another nightly run holds the lock"):
            NightlyLock(path, stale_after_s=3600).acquire()
    finally:
        proc.kill()
        proc.wait()


# 3. absurd numbers: a 400-digit candump timestamp, a 1e308 pixel --------------------------------

def _candump_with_time(tmp_path: Path, digits: str) -> Path:
    lines = gzip.decompress((SAMPLES / "capture.log.gz").read_bytes()).splitlines(keepends=True)[:400]
    rest = lines[5].split(b")", 1)[1]
    lines[5] = b"(" + digits.encode() + b")" + rest
    path = tmp_path / "huge.log"
    path.write_bytes(b"".join(lines))
    return path


def test_candump_400_digit_timestamp_is_a_malformed_line(tmp_path: Path) -> None:
    log = _candump_with_time(tmp_path, "9" * 400 + ".000001")
    args = ["capture", "--from-log", log, "--rig", SAMPLES / "rig.json", "-o", tmp_path / "raw.json"]
    res = _invoke(args)
    assert res.exit_code == 0, res.output
    assert "internal error" not in res.output and "malformed 1" in res.output, res.output
    _one_line_error(_invoke([*args, "--strict"]), 3, "huge.log", "line 6", "timestamp")


@pytest.mark.parametrize("value", [1e308, -1e308, 10 ** 400, 2e6])
def test_huge_pixel_in_job_data_is_invalid_input(tmp_path: Path, value: float) -> None:
    import json
    for p in OUT.glob("job*.json"):
        shutil.copy(p, tmp_path / p.name)
    data = json.loads((tmp_path / "job_data.json").read_text())
    data[1][0]["points"][0][0] = value
    (tmp_path / "job_data.json").write_text(json.dumps(data))
    res = _invoke(["solve", tmp_path / "job.json", "-o", tmp_path / "result.json"])
    where = "line 1" if value == 10 ** 400 else "[1][0].points[0]"   # that one is not a double
    _one_line_error(res, 3, "job_data.json", where)
    assert not (tmp_path / "result.json").exists()


# 4. directory inputs: exit 3 and one line, not click's usage block -----------------------------

def _dir_cases(d: Path, raw: Path) -> list[list[object]]:
    rig, res, sets, blinks = SAMPLES / "rig.json", OUT / "result.json", OUT / "sets.json", OUT / "blinks.json"
    o = d / "out.json"
    return [
        ["capture", "--from-log", d, "--rig", rig, "-o", o],
        ["capture", "--from-log", SAMPLES / "capture.log.gz", "--rig", d, "-o", o],
        ["filter", d, "--rig", rig, "-o", o],
        ["merge", blinks, d, "--rig", rig, "-o", o],
        ["job", d, "--rig", rig, "-o", o],
        ["job", sets, "--rig", rig, "--init-from", d, "-o", o],
        ["solve", d, "-o", o],
        ["export", d, "-f", "json", "-o", d / "exp"],
        ["report", d, "-o", d / "r.html"],
        ["report", res, "--sets", d, "-o", d / "r.html"],
        ["localize", d, "--calib", res, "-o", o],
        ["localize", raw, "--calib", d, "-o", o],
        ["validate", d],
        ["nightly", "--config", d, "--status"],
        ["track", "--calib", d, "--from-log", SAMPLES / "capture.log.gz", "--rig", rig, "-o", o],
        ["plan", "--rig", rig, "--calib", d, "-o", o],
        ["simulate", "--preset", "ceiling4", "--plan", d, "--out", d / "sim"],
    ]


def test_directory_inputs_are_invalid_input(raw: Path, tmp_path: Path) -> None:
    d = tmp_path / "adir"
    d.mkdir()
    for args in _dir_cases(d, raw):
        res = _invoke(args)
        line = _one_line_error(res, 3, str(d), "is a directory")
        assert line.startswith(f"pixart {args[0]}: error: "), (args, line)


# 5. numpy RuntimeWarnings do not leak to stderr ---------------------------------------------------

def test_numpy_runtime_warnings_do_not_reach_stderr(tmp_path: Path) -> None:
    """A stderr of 1e-300 px overflows the solver's weights (numpy warns); the user sees the
    stage's own lines only, the warnings only in the -vv debug log. A subprocess, because pytest
    records warnings itself."""
    import json
    import subprocess
    import sys
    for p in OUT.glob("job*.json"):
        shutil.copy(p, tmp_path / p.name)
    data = json.loads((tmp_path / "job_data.json").read_text())
    data[1][0]["stderr"][0] = 1e-300
    (tmp_path / "job_data.json").write_text(json.dumps(data))
    pixart = Path(sys.executable).with_name("pixart")
    args = [str(pixart), "solve", str(tmp_path / "job.json"), "-o", str(tmp_path / "result.json")]
    quiet = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert quiet.returncode in (0, 3, 4) and "internal error" not in quiet.stderr, quiet.stderr
    assert "Warning" not in quiet.stderr and "RuntimeWarning" not in quiet.stdout, quiet.stderr
    debug = subprocess.run([*args, "-vv"], capture_output=True, text=True, timeout=300)
    assert "RuntimeWarning" in debug.stderr    # still there for whoever debugs


# 6. `-o -` summaries name stdout -------------------------------------------------------------------

@pytest.mark.parametrize("stage", ["merge", "localize", "dbc", "report"])
def test_dash_output_summary_says_stdout(raw: Path, stage: str) -> None:
    args: list[object] = {
        "merge": ["merge", OUT / "blinks.json", "--rig", SAMPLES / "rig.json"],
        "localize": ["localize", raw, "--calib", OUT / "result.json"],
        "dbc": ["dbc", "--rig", SAMPLES / "rig.json"],
        "report": ["report", OUT / "result.json"],
    }[stage]
    res = CliRunner().invoke(cli, [str(a) for a in [*args, "-o", "-"]], catch_exceptions=True)
    assert res.exit_code == 0, res.output[-2000:]
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith(f"{stage}: ")]
    assert len(lines) == 1, res.stderr
    assert "<stdout>" in lines[0] and "<stdin>" not in lines[0], lines[0]


# 7. localize on a capture whose timestamps are all equal ------------------------------------------

def test_equal_timestamps_do_not_make_one_quadratic_window(tmp_path: Path) -> None:
    """All timestamps equal used to put the whole capture into one time window, whose association
    is quadratic (7 min on the sample night). A window now holds at most one sample's points per
    camera, so the work stays linear in the capture."""
    import re

    import numpy as np

    from pixart_cli import io
    from pixart_cli.localize.stage import POINTS_PER_SAMPLE, read_capture_obs
    from pixart_cli.models.result import Result
    text = gzip.decompress((SAMPLES / "capture.log.gz").read_bytes()).decode().splitlines(keepends=True)[:20000]
    log = tmp_path / "equal.log"
    log.write_text("".join(re.sub(r"^\(\d+\.\d+\)", "(1765000653.000000)", ln) for ln in text))
    raw = tmp_path / "raw.json"
    res = _invoke(["capture", "--from-log", log, "--rig", SAMPLES / "rig.json", "-o", raw])
    assert res.exit_code == 0, res.output
    calib = io.read_model(OUT / "result.json", Result)
    obs = read_capture_obs(str(raw), calib, {})
    assert len(obs.t) > 500 and np.ptp(obs.t) == 0
    for g in np.unique(obs.group):
        cams = obs.cam[obs.group == g]
        assert np.bincount(cams).max() <= POINTS_PER_SAMPLE, g
    res = _invoke(["localize", raw, "--calib", OUT / "result.json", "-o", tmp_path / "points.json"])
    assert res.exit_code == 0 and "internal error" not in res.output, res.output
