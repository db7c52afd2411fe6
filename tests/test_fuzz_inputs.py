"""Inputs that are not regular files (issue 12, medium): ``/dev/zero``, ``/dev/urandom``, a 1 GiB
sparse file, a FIFO and a bash ``<(...)`` process substitution given as every kind of input.

Each command runs in a subprocess whose peak memory (``ru_maxrss`` from ``os.wait4``) is measured,
under an address-space limit so that a reader that reads a device whole fails instead of taking
the machine. A device or the zeros / random bytes are refused with exit 3 and one line within
memory; a FIFO and ``<(...)`` give the same output as the regular file (paths and times aside),
without a hang. A table of every case is printed by ``python tests/test_fuzz_inputs.py``.

The chunk check (``formats.chunk.check_chunk``) is one function for every reader of a capture:
a hypothesis test mutates chunk values and asserts that validate, filter and localize all accept
or all refuse (exit 3 naming file and line)."""

from __future__ import annotations

import errno
import json
import os
import resource
import shutil
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = ROOT / "samples"
OUT = SAMPLES / "out"
PIXART = [sys.executable, "-m", "pixart_cli.cli"] if not (ROOT / ".venv/bin/pixart").exists() \
    else [str(ROOT / ".venv/bin/pixart")]
AS_LIMIT = 3 << 30            # address space of one command: a device read whole hits this
TIMEOUT_S = 120.0
PEAK_MB = 400                 # peak RSS allowed for a refused input (imports are ~100-150 MB)
VARIANTS = ("zero", "urandom", "sparse", "fifo", "procsub")


@dataclass
class Kind:
    """One kind of input: the command (``{}`` = the input under test; names in ``work`` otherwise),
    the regular file it reads, the output to compare (None: exit code only)."""

    name: str
    args: list[str]
    regular: str
    output: str | None = None
    suffix: str = ".json"
    digest_at_start: bool = False   # the output's header names the input's sha256 before it is read


KINDS = [
    Kind("rig", ["dbc", "--rig", "{}", "-o", "{out}/x.dbc"], "rig.json", "x.dbc"),
    Kind("raw.json (filter)", ["filter", "--rig", "rig.json", "{}", "--session", "raw", "-o", "{out}/blinks.json"],
         "raw.json", "blinks.json"),
    Kind("raw.json (validate)", ["validate", "{}"], "raw.json"),
    Kind("blinks", ["merge", "--rig", "rig.json", "{}", "-o", "{out}/sets.json"], "blinks.json", "sets.json"),
    Kind("sets", ["job", "--rig", "rig.json", "{}", "-o", "{out}/job.json"], "sets.json", "job.json"),
    Kind("job", ["solve", "{}", "-o", "{out}/result.json"], "job.json", None),
    Kind("result", ["export", "-f", "opencv", "{}", "-o", "{out}/exp"], "result.json", None),
    Kind("points", ["report", "result.json", "--localize", "{}", "-o", "{out}/r.html"], "points.json", None),
    Kind("plan", ["simulate", "--rig", "rig.json", "--plan", "{}", "--out", "{out}/sim"], "plan.json", None),
    Kind("capture --from-log", ["capture", "--rig", "rig.json", "--from-log", "{}", "-o", "{out}/raw.json"],
         "capture.log", "raw.json", ".log", digest_at_start=True),
    Kind("localize (raw.json)", ["localize", "--calib", "result.json", "{}", "-o", "{out}/points.json"],
         "raw.json", "points.json"),
    Kind("localize (blinks)", ["localize", "--calib", "result.json", "{}", "-o", "{out}/points.json"],
         "blinks.json", "points.json"),
    Kind("track replay", ["track", "--rig", "sim/rig.json", "--calib", "result.json", "--from-log", "{}",
                          "-o", "{out}/poses.jsonl"], "sim/capture.log", "poses.jsonl", ".log"),
]


@dataclass
class Run:
    code: int
    peak_mb: float
    seconds: float
    stderr: str


def _limit() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (AS_LIMIT, AS_LIMIT))


def run_measured(args: list[str], cwd: Path, bash: bool = False, feed: tuple[Path, Path] | None = None) -> Run:
    """Run a command (``bash``: a bash command line, exec'd so the measured process is pixart),
    return exit code, peak RSS (MB) and stderr. ``feed`` = (FIFO, file): a thread writes the file
    into the FIFO once the command opens it."""
    err = cwd / ".stderr"
    t0 = time.monotonic()
    with open(err, "wb") as eh, open(os.devnull, "wb") as nh:
        cmd = ["bash", "-c", "exec " + " ".join(args)] if bash else args
        proc = subprocess.Popen(cmd, cwd=cwd, stdout=nh, stderr=eh, stdin=subprocess.DEVNULL,
                                preexec_fn=_limit)
        writer = None
        done = threading.Event()
        if feed is not None:
            writer = threading.Thread(target=_feed, args=(feed[0], feed[1], done), daemon=True)
            writer.start()
        timer = threading.Timer(TIMEOUT_S, proc.kill)
        timer.start()
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        finally:
            timer.cancel()
            done.set()
        proc.returncode = os.waitstatus_to_exitcode(status)
        if writer is not None:
            writer.join(5)
    return Run(proc.returncode, usage.ru_maxrss / 1024, time.monotonic() - t0, err.read_text(errors="replace"))


def _feed(fifo: Path, src: Path, done: threading.Event) -> None:
    """Write ``src`` into ``fifo`` when a reader opens it (give up when the command ended)."""
    while True:
        try:
            fd = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
            break
        except OSError as exc:
            if exc.errno != errno.ENXIO or done.is_set():
                return
            time.sleep(0.01)
    os.set_blocking(fd, True)
    try:
        with open(src, "rb") as fh:
            while block := fh.read(1 << 16):
                os.write(fd, block)
    except OSError:
        pass                    # the reader refused the input and closed it
    finally:
        os.close(fd)


def make_work(d: Path) -> Path:
    """The sample night's files in ``d`` (rig, capture log and raw.json, blinks, sets, job, result,
    points, a plan) and the sparse 1 GiB file."""
    for name in ("blinks.json", "sets.json", "result.json", "points.json"):
        shutil.copy(OUT / name, d / name)
    for p in OUT.glob("job*.json"):
        shutil.copy(p, d / p.name)
    shutil.copy(SAMPLES / "rig.json", d / "rig.json")
    import gzip

    with gzip.open(SAMPLES / "capture.log.gz", "rb") as fh:
        lines = fh.read().splitlines(keepends=True)
    (d / "capture.log").write_bytes(b"".join(lines[:40_000]))
    for args in (["capture", "--rig", "rig.json", "--from-log", "capture.log", "-o", "raw.json"],
                 ["plan", "--rig", "rig.json", "-n", "3", "-o", "plan.json"],
                 ["simulate", "--preset", "ceiling4", "--robots", "1", "--duration-s", "3", "--out", "sim"]):
        res = subprocess.run([*PIXART, *args], cwd=d, capture_output=True, text=True)
        assert res.returncode == 0, (args, res.stderr[-2000:])
    with open(d / "sparse", "wb") as fh:
        fh.truncate(1 << 30)
    return d


def _args(kind: Kind, path: str, out: Path) -> list[str]:
    return [*PIXART, *(a.replace("{out}", str(out)) if a != "{}" else path for a in kind.args)]


def run_job_data(work: Path, variant: str) -> Run:
    """``solve`` of a job whose ``data_file`` (a path inside a file) is a device (through a symlink
    in the job's folder), the sparse file or a FIFO: refused, exit 3 (a referenced file must be a
    regular file in the folder, at most 512 MiB: ``io.referenced_file``); no process substitution
    (the name is inside a file)."""
    jd = work / f"jd-{variant}"
    shutil.rmtree(jd, ignore_errors=True)
    jd.mkdir()
    for p in work.glob("job*.json"):
        shutil.copy(p, jd / p.name)
    (jd / "job_data.json").unlink()
    if variant in ("zero", "urandom"):
        (jd / "job_data.json").symlink_to(f"/dev/{variant}")
    elif variant == "sparse":
        os.link(work / "sparse", jd / "job_data.json")
    else:
        os.mkfifo(jd / "job_data.json")
    return run_measured([*PIXART, "solve", "job.json", "-o", "result.json"], jd)


def run_case(work: Path, kind: Kind, variant: str) -> Run:
    out = work / f"out-{variant}"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir()
    if variant in ("zero", "urandom"):
        return run_measured(_args(kind, f"/dev/{variant}", out), work)
    if variant == "sparse":
        sparse = work / f"sparse{kind.suffix}"
        if not sparse.exists():
            os.link(work / "sparse", sparse)
        return run_measured(_args(kind, str(sparse), out), work)
    if variant == "fifo":
        fifo = work / f"fifo{kind.suffix}"
        if fifo.exists():
            fifo.unlink()
        os.mkfifo(fifo)
        return run_measured(_args(kind, str(fifo), out), work, feed=(fifo, work / kind.regular))
    if variant == "procsub":
        args = _args(kind, f"<(cat {kind.regular})", out)
        return run_measured([a if a.startswith("<(") else _quote(a) for a in args], work, bash=True)
    if variant == "regular":
        return run_measured(_args(kind, kind.regular, out), work)
    raise ValueError(variant)


def _quote(a: str) -> str:
    import shlex

    return shlex.quote(a)


def normalized(path: Path) -> Any:
    """An output with what may differ between two reads of the same bytes removed: times, paths
    of the input, argv."""
    data = path.read_bytes()
    if path.suffix == ".dbc":
        return data.decode()
    if path.suffix == ".jsonl" or path.name == "raw.json":
        return [_strip(json.loads(line)) for line in data.splitlines() if line.strip()]
    return _strip(json.loads(data))


_VOLATILE = {"created_utc", "argv", "path", "source", "tool_version", "start_time_s", "session"}


def _strip(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: (_strip(v) if k not in _VOLATILE or k == "source" else None) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def one_error_line(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ": error: " in ln]


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_work(tmp_path_factory.mktemp("inputs"))


def _check_refused(run: Run, what: str) -> None:
    assert run.code == 3, (what, run.code, run.stderr[-1500:])
    assert "Traceback" not in run.stderr and "internal error" not in run.stderr, run.stderr[-1500:]
    assert len(one_error_line(run.stderr)) == 1, run.stderr[-1500:]
    assert run.peak_mb < PEAK_MB, (what, run.peak_mb)


DEVICE_KINDS = ["raw.json (validate)", "blinks"]     # the fast suite; every kind: the slow test
PIPE_KINDS = ["raw.json (filter)", "localize (raw.json)"]


def _kind(name: str) -> Kind:
    return next(k for k in KINDS if k.name == name)


@pytest.mark.parametrize("variant", ["zero", "urandom", "sparse"])
@pytest.mark.parametrize("name", DEVICE_KINDS)
def test_device_and_sparse_inputs_are_refused_within_memory(work: Path, name: str, variant: str) -> None:
    _check_refused(run_case(work, _kind(name), variant), f"{name} {variant}")


@pytest.mark.parametrize("variant", ["fifo", "procsub"])
@pytest.mark.parametrize("name", PIPE_KINDS)
def test_fifo_and_process_substitution_read_like_the_file(work: Path, name: str, variant: str) -> None:
    _same_as_regular(work, _kind(name), variant)


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["zero", "urandom", "sparse", "fifo"])
def test_a_job_data_file_that_is_no_regular_file_is_refused(work: Path, variant: str) -> None:
    _check_refused(run_job_data(work, variant), f"job_data {variant}")


def test_stdin_zeros_refused_and_a_piped_capture_sniffed_once(work: Path) -> None:
    """``- < /dev/zero`` is refused at the first bytes; localize reads a capture piped to stdin
    (its first line is sniffed to tell a capture from blinks, then the same stream is read)."""
    run = run_measured(["bash", "-c", f"exec {PIXART[0]} validate - < /dev/zero"], work)
    _check_refused(run, "validate - < /dev/zero")
    out = work / "out-stdin"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir()
    kind = _kind("localize (raw.json)")
    run_case(work, kind, "regular")
    run = run_measured(["bash", "-c", f"cat raw.json | exec {PIXART[0]} localize --calib result.json - "
                        f"-o {out}/points.json"], work)
    assert run.code == 0, run.stderr[-1500:]
    got, expected = normalized(out / "points.json"), normalized(work / "out-regular" / "points.json")
    raw_digest = expected["source"]["sha256"]
    assert got["source"]["sha256"] is None                                # stdin: no digest
    expected["source"]["sha256"] = None
    for inp in expected["provenance"]["inputs"]:
        if inp["sha256"] == raw_digest:
            inp["sha256"] = None
    assert got == expected


def _same_as_regular(work: Path, kind: Kind, variant: str) -> None:
    reg = run_case(work, kind, "regular")
    assert reg.code == 0, reg.stderr[-1500:]
    expected = normalized(work / "out-regular" / kind.output) if kind.output else None
    run = run_case(work, kind, variant)
    assert run.seconds < TIMEOUT_S and run.code == 0, (kind.name, variant, run.code, run.stderr[-1500:])
    if kind.output:
        got = normalized(work / f"out-{variant}" / kind.output)
        if kind.digest_at_start and got[0]["source"]["sha256"] is None:
            # capture writes the log's digest into its header, taken (for a regular file) by a
            # thread before the log is read; a pipe's digest is only known at its end: null
            expected[0]["source"]["sha256"] = None
        # sha256 fields are compared too: a pipe's provenance digest is taken while it is read
        assert got == expected, f"{kind.name} from a {variant}: output differs from the regular file's"


@pytest.mark.slow
@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("name", [k.name for k in KINDS])
def test_every_input_kind(work: Path, name: str, variant: str) -> None:
    kind = _kind(name)
    if variant in ("fifo", "procsub"):
        _same_as_regular(work, kind, variant)
    else:
        _check_refused(run_case(work, kind, variant), f"{name} {variant}")


def main() -> None:
    """Print the table: exit code / peak memory (MB) per input kind and variant."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        work = make_work(Path(tmp))
        print("| input | " + " | ".join(VARIANTS) + " |")
        print("|---|" + "---|" * len(VARIANTS))
        only = sys.argv[1:]
        for kind in KINDS:
            if only and not any(o in kind.name for o in only):
                continue
            cells = []
            for variant in VARIANTS:
                r = run_case(work, kind, variant)
                cells.append(f"{r.code} / {r.peak_mb:.0f} MB / {r.seconds:.1f} s")
                if r.code not in (0, 3) or r.code == 3 and variant in ("fifo", "procsub"):
                    print(f"  {kind.name} {variant}: {r.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
            print(f"| {kind.name} | " + " | ".join(cells) + " |", flush=True)
        if not only or any(o in "job_data" for o in only):
            cells = []
            for variant in VARIANTS:
                if variant == "procsub":
                    cells.append("n/a (a path inside job.json)")
                    continue
                r = run_job_data(work, variant)
                cells.append(f"{r.code} / {r.peak_mb:.0f} MB / {r.seconds:.1f} s")
            print("| job_data (data_file of job.json) | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()


# -- one chunk check for every reader of a capture ------------------------------------------------

CHUNK_VALUES = [None, True, False, -1, 0, 1, 3, 4, 8, 9, 1023, 65_535, 65_536, 2 ** 29, 2 ** 70, 10 ** 400,
                1.5, 5.0, -0.0, 1e11, -1e11, 1e308, "x", "", "0A", "0a0b", "ZZ", [], {}, [1], {"a": 1}]


@pytest.fixture(scope="module")
def small_capture(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[bytes]]:
    """A capture of the sample night's first 6,000 log lines (header, one chunk, trailer) and the
    files filter and localize need."""
    from click.testing import CliRunner

    from pixart_cli.cli import cli

    d = tmp_path_factory.mktemp("chunks")
    import gzip

    with gzip.open(SAMPLES / "capture.log.gz", "rb") as fh:
        (d / "capture.log").write_bytes(b"".join(fh.readline() for _ in range(6000)))
    shutil.copy(SAMPLES / "rig.json", d / "rig.json")
    shutil.copy(OUT / "result.json", d / "result.json")
    res = CliRunner().invoke(cli, ["capture", "--rig", str(d / "rig.json"), "--from-log", str(d / "capture.log"),
                                   "-o", str(d / "raw.json")])
    assert res.exit_code == 0, res.output
    lines = (d / "raw.json").read_bytes().splitlines(keepends=True)
    assert [json.loads(ln)["type"] for ln in lines] == ["header", "chunk", "trailer"]
    return d, lines


def _chunk_outcome(args: list[str]) -> tuple[int, str | None]:
    """(exit code, the error text when the chunk line was refused, else None)."""
    from click.testing import CliRunner

    from pixart_cli.cli import cli

    res = CliRunner().invoke(cli, args, catch_exceptions=True)
    text = res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), (args, repr(res.exception))
    assert "Traceback" not in text and "internal error" not in text, (args, text[-2000:])
    assert res.exit_code in (0, 1, 3), (args, res.exit_code, text[-2000:])
    errors = [ln for ln in text.splitlines() if ": error: " in ln]
    if res.exit_code == 3:
        assert len(errors) == 1, text[-2000:]
        if "raw.json: line 2: " in errors[0]:
            return 3, errors[0].split(": error: ", 1)[1]
    return res.exit_code, None


def test_validate_filter_and_localize_agree_on_every_mutated_chunk(small_capture: tuple[Path, list[bytes]]) -> None:
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    from pixart_cli.formats.chunk import CHUNK_COLUMNS

    d, lines = small_capture
    chunk = json.loads(lines[1])
    n = len(chunk["t_s"])
    case = d / "case"
    case.mkdir(exist_ok=True)
    raw = case / "raw.json"
    examples = int(os.environ.get("PIXART_FUZZ_EXAMPLES", "25"))

    @settings(max_examples=examples, deadline=None, derandomize="PIXART_FUZZ_EXAMPLES" not in os.environ,
              suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
    @given(st.sampled_from(["value", "value", "value", "value", "column", "drop", "extra", "seq", "length"]),
           st.sampled_from(CHUNK_COLUMNS), st.integers(0, n - 1), st.sampled_from(CHUNK_VALUES))
    def check(how: str, col: str, at: int, value: Any) -> None:
        obj = json.loads(lines[1])
        if how == "value":
            obj[col][at] = value
        elif how == "column":
            obj[col] = value
        elif how == "drop":
            del obj[col]
        elif how == "extra":
            obj["extra"] = value
        elif how == "seq":
            obj["seq"] = value
        else:
            obj[col] = obj[col][:at]
        raw.write_bytes(lines[0] + json.dumps(obj).encode() + b"\n" + lines[2])
        outcomes = {
            "validate": _chunk_outcome(["validate", str(raw)]),
            "filter": _chunk_outcome(["filter", "--rig", str(d / "rig.json"), str(raw), "-o", str(case / "b.json")]),
            "localize": _chunk_outcome(["localize", "--calib", str(d / "result.json"), str(raw),
                                        "-o", str(case / "p.json")]),
        }
        refused = {tool: msg for tool, (_, msg) in outcomes.items()}
        assert len(set(refused.values())) == 1, (how, col, at, value, outcomes)

    check()


def test_the_chunk_cases_of_the_issue_are_refused_alike(small_capture: tuple[Path, list[bytes]]) -> None:
    """Values a reader once took (filter) or crashed on (localize) while validate refused them."""
    d, lines = small_capture
    case = d / "case"
    case.mkdir(exist_ok=True)
    raw = case / "raw.json"
    for col, value in (("xa", "12"), ("xa", 1.5), ("xa", True), ("t_s", None), ("t_s", "1"), ("camera_id", 2.5),
                       ("slot", [0]), ("data", 7), ("can_id", -1), ("dlc", 9), ("yb", {"a": 1}), ("ya", 2 ** 70)):
        obj = json.loads(lines[1])
        obj[col][0] = value
        raw.write_bytes(lines[0] + json.dumps(obj).encode() + b"\n" + lines[2])
        msgs = {_chunk_outcome(args)[1] for args in (
            ["validate", str(raw)],
            ["filter", "--rig", str(d / "rig.json"), str(raw), "-o", str(case / "b.json")],
            ["localize", "--calib", str(d / "result.json"), str(raw), "-o", str(case / "p.json")])}
        assert len(msgs) == 1 and None not in msgs, (col, value, msgs)
        assert f"{col}[0]" in msgs.pop()


# -- the read-once machinery itself (formats.source) ---------------------------------------------

def _writer(fifo: Path, parts: list[bytes], pause_s: float = 0.0) -> threading.Thread:
    def run() -> None:
        with open(fifo, "wb", buffering=0) as fh:
            for part in parts:
                fh.write(part)
                time.sleep(pause_s)
    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def test_a_fifo_is_hashed_while_read_and_a_sniff_hands_its_bytes_on(tmp_path: Path) -> None:
    import gzip
    import hashlib

    from pixart_cli import io

    data = b"".join(b'{"line": %d}\n' % i for i in range(200_000))     # ~3 MB, more than a pipe holds
    stored = gzip.compress(data)
    fifo = tmp_path / "in.gz"
    os.mkfifo(fifo)
    # the gzip magic arrives one byte at a time: still sniffed
    t = _writer(fifo, [stored[:1], stored[1:2], stored[2:]], pause_s=0.05)
    with io.open_input(fifo) as src:
        first = src.stream.readline()                 # a sniffing reader stops after one line ...
    assert src.gzip and first == b'{"line": 0}\n'
    assert io.read_bytes(fifo) == data                # ... the next reader gets every byte
    t.join(10)
    assert io.sha256_file(fifo) == hashlib.sha256(stored).hexdigest()   # not opened again
    assert io.input_file(fifo)["sha256"] == hashlib.sha256(stored).hexdigest()


def test_caps_refuse_before_reading_whole(tmp_path: Path) -> None:
    from pixart_cli.errors import InvalidInput
    from pixart_cli.formats.source import open_source

    p = tmp_path / "big.json"
    p.write_bytes(b"[" + b"1," * 600_000 + b"1]")
    with open_source(p) as src, pytest.raises(InvalidInput, match="larger than 1 MiB"):
        src.read_all(max_bytes=1 << 20, json_text=True)
    p.write_bytes(b'{"a": 1}\n' + b"x" * (3 << 20) + b"\n")
    with open_source(p) as src, pytest.raises(InvalidInput, match="line 2: longer than 2 MiB"):
        list(src.lines(max_line=2 << 20))
    p.write_bytes(b"(1700000000.000000) can0 064#00\n")       # a CAN log given for a JSON document
    with open_source(p) as src, pytest.raises(InvalidInput, match="line 1 column 1: not valid JSON"):
        src.read_all(json_text=True)
    p.write_bytes(b'{"a": "\x00"}')
    with open_source(p) as src, pytest.raises(InvalidInput, match="byte 0x00 at offset 7"):
        src.read_all(json_text=True)


def test_a_gzip_sniff_of_a_pipe_keeps_its_bytes_for_the_reader(tmp_path: Path) -> None:
    """``io.is_gzip`` then ``io.open_text`` of one FIFO (what a log reader does: sniff, then read
    through python-can with a stream) reads every line."""
    from pixart_cli import io

    text = "".join(f"line {i}\n" for i in range(100_000))
    fifo = tmp_path / "log.asc"
    os.mkfifo(fifo)
    t = _writer(fifo, [text.encode()])
    assert not io.is_gzip(fifo)
    with io.open_text(fifo) as fh:
        assert fh.read() == text
    t.join(10)
