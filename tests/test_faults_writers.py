"""Fault injection, one test per writer and fault (issue 12 item 4): every command that writes runs as
a real subprocess and is hit by a full disk (RLIMIT_FSIZE, the kernel's file-size limit: EFBIG; a
full tmpfs: ENOSPC, when this user may mount one; writing onto a full character device), by SIGKILL
and SIGINT at several moments of its write, and is given special outputs (a symlink, a FIFO, a
character device, ``-``).

Properties: the previous good output is byte-identical afterwards (a folder: every name and byte),
no temporary name is left after a failure or SIGINT (a SIGKILL may leave a ``.*.tmp`` name, which
the next run neither takes as its output nor trips over), the exit code is the documented one (a
full disk: 1 with one ``cannot write`` line; SIGINT: 130, ``interrupted``), no traceback. The
moments to kill at are opened by ``PIXART_WRITE_HOOK`` (pixart_cli/formats/output.py: a sleep after
the temporary file is created, and after everything is written, before the switch); capture's
replay is killed by watching its temporary file grow.

Fast by default on a representative writer of each kind (one file, a set, a folder, a stream); the
whole matrix (every writer, every export format, nightly) is marked slow.
"""

from __future__ import annotations

import contextlib
import os
import re
import resource
import shutil
import signal
import stat
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.conftest import ENVIRONMENT_SKIP, read_in_background, run_killed

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = ROOT / "samples"
PIXART = str(Path(sys.executable).parent / "pixart")
TEMP = re.compile(r"^\..+\.tmp(\.old)?$")
SENTINEL = b"previous good output\n"
slow = pytest.mark.slow


# --------------------------------------------------------------------------------------------------
# the writers


@dataclass(frozen=True)
class Writer:
    """One command that writes: its arguments for an output path, what it writes there."""

    name: str
    args: Callable[[Path, str], list[str]]   # (inputs folder, output path) -> argv after `pixart`
    out: str                # the output's name in the output folder
    kind: str               # file | set | dir
    members: tuple[str, ...] = ()   # set: the other files of the set (beside the output)
    streams: bool = True    # takes '-' / a FIFO / a character device as its output
    validates: bool = True  # `pixart validate` knows the output

    def argv(self, inp: Path, out: Path | str) -> list[str]:
        return [PIXART, "-q", *self.args(inp, str(out))]


def _export(fmt: str) -> Writer:
    return Writer(f"export-{fmt}", lambda i, o: ["export", str(i / "result.json"), "-f", fmt, "-o", o],
                  "ex", "dir", streams=False, validates=False)


JOB_DATA = ("job_data.json", "job_data_missing_0.json", "job_data_missing_1.json",
            "job_data_missing_2.json", "job_data_missing_3.json")
WRITERS = {w.name: w for w in [
    Writer("capture", lambda i, o: ["capture", "--rig", str(i / "rig.json"), "--from-log",
                                    str(i / "capture.log.gz"), "-o", o], "raw.json", "file"),
    Writer("filter", lambda i, o: ["filter", str(i / "raw.json"), "--rig", str(i / "rig.json"), "-o", o],
           "blinks.json", "file"),
    Writer("merge", lambda i, o: ["merge", str(i / "blinks.json"), "--rig", str(i / "rig.json"), "-o", o],
           "sets.json", "file"),
    Writer("job", lambda i, o: ["job", "--rig", str(i / "rig.json"), str(i / "sets.json"), "-o", o],
           "job.json", "set", JOB_DATA, streams=False),
    Writer("solve", lambda i, o: ["solve", str(i / "job.json"), "-o", o], "result.json", "file"),
    Writer("report", lambda i, o: ["report", str(i / "result.json"), "-o", o], "report.html", "file",
           validates=False),
    Writer("localize", lambda i, o: ["localize", str(i / "blinks.json"), "--calib", str(i / "result.json"),
                                     "-o", o], "points.json", "file"),
    Writer("dbc", lambda i, o: ["dbc", "--rig", str(i / "rig.json"), "-o", o], "rig.dbc", "file",
           validates=False),
    Writer("plan", lambda i, o: ["plan", "--rig", str(i / "rig.json"), "-n", "2", "-o", o], "plan.json",
           "set", ("plan.png",), validates=False),
    *(_export(f) for f in ("json", "opencv", "ros", "pixart-ros", "visgeom", "all")),
]}
FAST = {"dbc", "job", "export-json"}   # a file, a set, a folder; the rest is slow


def _params(names: list[str] | None = None, fast: set[str] = FAST) -> list[object]:
    return [pytest.param(n, marks=() if n in fast else slow, id=n) for n in (names or list(WRITERS))]


def _stream_writers() -> list[object]:
    return _params([n for n, w in WRITERS.items() if w.streams], fast={"dbc"})


@pytest.fixture(scope="module")
def inp(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Every writer's inputs: the sample rig and log, its capture and the sample pipeline files."""
    d = tmp_path_factory.mktemp("inputs")
    for name in ("rig.json", "capture.log.gz"):
        shutil.copy(SAMPLES / name, d / name)
    for f in (SAMPLES / "out").glob("*.json"):
        shutil.copy(f, d / f.name)
    res = subprocess.run([PIXART, "-q", "capture", "--rig", str(d / "rig.json"), "--from-log",
                          str(d / "capture.log.gz"), "-o", str(d / "raw.json")], capture_output=True)
    assert res.returncode == 0, res.stderr
    return d


@pytest.fixture(scope="module")
def export_names(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[str]]:
    """Per export writer, the relative paths it writes (from an in-process export)."""
    from pixart_cli import io
    from pixart_cli.export import FORMATS
    from pixart_cli.export import stage as export
    from pixart_cli.models.result import Result

    result = io.read_model(SAMPLES / "out" / "result.json", Result)
    out = {}
    for fmt in [*FORMATS, "all"]:
        d = tmp_path_factory.mktemp(f"names-{fmt}") / "ex"
        for one in (FORMATS if fmt == "all" else [fmt]):
            export.run(result, one, d / one if fmt == "all" else d, result_path=SAMPLES / "out" / "result.json")
        out[f"export-{fmt}"] = sorted(str(p.relative_to(d)) for p in d.rglob("*") if p.is_file())
    return out


def _previous(w: Writer, folder: Path, export_names: dict[str, list[str]]) -> None:
    """A previous good output at every name the writer writes (content it never writes)."""
    if w.kind == "dir":
        names = export_names[w.name]
        for rel in names:
            p = folder / w.out / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(SENTINEL + rel.encode() + b"\n")
        return
    for name in (w.out, *w.members):
        (folder / name).write_bytes(SENTINEL + name.encode() + b"\n")


# --------------------------------------------------------------------------------------------------
# tools


def snapshot(folder: Path) -> dict[str, object]:
    """Every name under ``folder`` (links not followed) with its bytes / link text / kind."""
    out: dict[str, object] = {}
    for root, dirs, files in os.walk(folder):
        for name in dirs + files:
            p = Path(root) / name
            st = p.lstat()
            rel = str(p.relative_to(folder))
            if stat.S_ISLNK(st.st_mode):
                out[rel] = ("link", os.readlink(p))
            elif stat.S_ISREG(st.st_mode):
                out[rel] = p.read_bytes()
            elif stat.S_ISDIR(st.st_mode):
                out[rel] = "dir"
            else:
                out[rel] = ("node", stat.S_IFMT(st.st_mode))
    return out


def temps(folder: Path) -> list[str]:
    """Temporary names (``.<name>.<random>.tmp``) anywhere under ``folder``."""
    return [str(p.relative_to(folder)) for p in folder.rglob(".*") if TEMP.match(p.name)]


def without_temps(snap: dict[str, object]) -> dict[str, object]:
    return {k: v for k, v in snap.items() if not any(TEMP.match(part) for part in Path(k).parts)}


def _limit_fsize(limit: int) -> Callable[[], None]:
    def pre() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return pre


def run(argv: list[str], *, env: dict[str, str] | None = None, preexec: Callable[[], None] | None = None,
        timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(argv, capture_output=True, text=True, env={**os.environ, **(env or {})},
                          preexec_fn=preexec, timeout=timeout)


def one_line_error(err: str, *words: str) -> str:
    assert "Traceback" not in err and "internal error" not in err, err[-3000:]
    lines = [ln for ln in err.splitlines() if ": error: " in ln]
    assert len(lines) == 1, err[-3000:]
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def _check_output(w: Writer, path: Path) -> None:
    """The output a clean run left is a whole, valid file (folder: every file there)."""
    if w.validates:
        res = run([PIXART, "validate", str(path)])
        assert res.returncode == 0, res.stderr
    elif w.kind == "dir":
        assert not temps(path)
        assert all(SENTINEL not in p.read_bytes() for p in path.rglob("*") if p.is_file())
    else:
        data = path.read_bytes()
        assert data and SENTINEL not in data


# --------------------------------------------------------------------------------------------------
# a full disk


@pytest.mark.parametrize("name", _params(fast=FAST | {"capture"}))
def test_file_size_limit_keeps_the_previous_output(name: str, inp: Path, tmp_path: Path,
                                                   export_names: dict[str, list[str]]) -> None:
    """RLIMIT_FSIZE (EFBIG) at 512 bytes: every writer's first real file passes it."""
    w = WRITERS[name]
    _previous(w, tmp_path, export_names)
    before = snapshot(tmp_path)
    res = run(w.argv(inp, tmp_path / w.out), preexec=_limit_fsize(512))
    assert res.returncode == 1, res.stderr
    one_line_error(res.stderr, "cannot write", "File too large")
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("name", _stream_writers())
def test_full_device_is_a_one_line_failure(name: str, inp: Path, tmp_path: Path) -> None:
    """Writing onto a full character device (ENOSPC, like /dev/full): exit 1, one line, the
    device node still there (not replaced by a regular file)."""
    dev = tmp_path / "full"
    try:
        os.mknod(dev, stat.S_IFCHR | 0o666, os.makedev(1, 7))
    except (PermissionError, OSError):
        dev = Path("/dev/full")
        if not dev.exists():
            pytest.skip(ENVIRONMENT_SKIP + "no /dev/full")
    w = WRITERS[name]
    res = run(w.argv(inp, dev))
    assert res.returncode == 1, res.stderr
    one_line_error(res.stderr, "cannot write", "No space left")
    assert stat.S_ISCHR(dev.lstat().st_mode)


@contextlib.contextmanager
def full_tmpfs(folder: Path, size: str = "2m") -> Iterator[Path]:
    """A tmpfs mounted at ``folder`` (skips when this user cannot mount); yields a filler path:
    call fill() to take all the space left."""
    folder.mkdir(exist_ok=True)
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip(ENVIRONMENT_SKIP + "mounting a tmpfs needs root")
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
                         capture_output=True)
    if res.returncode != 0:
        pytest.skip(ENVIRONMENT_SKIP + f"cannot mount a tmpfs: {res.stderr.decode().strip()}")
    try:
        yield folder / ".filler"
    finally:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True)


def fill(filler: Path) -> None:
    """Take every free byte of the filesystem holding ``filler``."""
    with open(filler, "ab", buffering=0) as fh:
        for size in (65536, 512, 1):
            with contextlib.suppress(OSError):
                while True:
                    fh.write(b"\0" * size)


@pytest.mark.parametrize("name", _params(fast={"export-json"}))
def test_full_filesystem_keeps_the_previous_output(name: str, inp: Path, tmp_path: Path,
                                                   export_names: dict[str, list[str]]) -> None:
    """A real ENOSPC: the previous output on a tmpfs that is then filled to the last byte."""
    w = WRITERS[name]
    with full_tmpfs(tmp_path / "disk") as filler:
        folder = filler.parent / "o"
        folder.mkdir()
        _previous(w, folder, export_names)
        fill(filler)
        before = snapshot(folder)
        res = run(w.argv(inp, folder / w.out))
        assert res.returncode == 1, res.stderr
        one_line_error(res.stderr, "No space left")
        assert snapshot(folder) == before


# --------------------------------------------------------------------------------------------------
# SIGKILL and SIGINT mid-write

HOOK = "PIXART_WRITE_HOOK"
MARK = "PIXART_WRITE_HOOK_MARK"   # the hook creates this file when it reaches its moment
MOMENTS = {"file": "data", "set": "set", "dir": "dir"}   # everything written, before the switch


def _kill_cases() -> list[object]:
    cases: list[object] = []
    for n, w in WRITERS.items():
        if n == "capture":
            continue
        for moment in ("tmp", MOMENTS[w.kind]):
            for sig in (signal.SIGKILL, signal.SIGINT, signal.SIGTERM):
                fast = (n, moment, sig) in {("job", "set", signal.SIGINT), ("job", "set", signal.SIGKILL),
                                            ("solve", "set", signal.SIGTERM),
                                            ("export-json", "dir", signal.SIGINT),
                                            ("dbc", "data", signal.SIGKILL)}
                cases.append(pytest.param(n, moment, sig, marks=() if fast else slow,
                                          id=f"{n}-{moment}-{sig.name}"))
    return cases


@pytest.mark.parametrize(("name", "moment", "sig"), _kill_cases())
def test_killed_mid_write_keeps_the_previous_output(name: str, moment: str, sig: signal.Signals,
                                                    inp: Path, tmp_path: Path,
                                                    export_names: dict[str, list[str]]) -> None:
    """Killed while its temporary file is empty (``tmp``) or once everything is written and not
    yet switched: the previous output stays; SIGINT / SIGTERM leave no temporary name and exit
    130 / 143."""
    w = WRITERS[name]
    folder = tmp_path / "o"
    folder.mkdir()
    _previous(w, folder, export_names)
    before = snapshot(folder)
    mark = tmp_path / "mark"
    rc, err = run_killed(w.argv(inp, folder / w.out), sig, mark.exists,
                         env={HOOK: f"{moment}:120", MARK: str(mark)})
    assert temps(folder) or sig != signal.SIGKILL   # the moment is one with a temporary name
    if sig != signal.SIGKILL:   # SIGINT and SIGTERM: the same clean stop, 128 + the signal
        assert rc == 128 + sig, err
        one_line_error(err, "interrupted" if sig == signal.SIGINT else "terminated")
        assert snapshot(folder) == before, temps(folder)
    else:
        assert rc == -sig, err
        assert without_temps(snapshot(folder)) == before
    # the next run is not misled by what a killed one left
    res = run(w.argv(inp, folder / w.out))
    assert res.returncode == 0, res.stderr
    _check_output(w, folder / w.out)


def _capture_cases() -> list[object]:
    return [pytest.param(sig, size, marks=() if (sig, size) == (signal.SIGINT, 1 << 20) else slow,
                         id=f"{sig.name}-{size}")
            for sig in (signal.SIGKILL, signal.SIGINT) for size in (0, 1 << 20, 8 << 20)]


@pytest.mark.parametrize(("sig", "size"), _capture_cases())
def test_capture_replay_killed_mid_write(sig: signal.Signals, size: int, inp: Path, tmp_path: Path) -> None:
    """capture --from-log killed once its temporary file holds ``size`` bytes (the whole raw.json
    is ~13 MB): after SIGKILL the previous raw.json is byte-identical; SIGINT is a stop, and the
    output is then the frames read so far, a whole capture file (never a torn one)."""
    w = WRITERS["capture"]
    folder = tmp_path / "o"
    folder.mkdir()
    _previous(w, folder, {})
    before = snapshot(folder)

    def grown() -> bool:
        found = [p for p in folder.glob(".*.tmp")]
        with contextlib.suppress(OSError):
            return any(p.stat().st_size >= size for p in found)
        return False

    rc, err = run_killed(w.argv(inp, folder / w.out), sig, grown)
    if rc == 0:
        pytest.skip(ENVIRONMENT_SKIP + "the replay finished before the signal landed")   # a very fast machine
    if sig == signal.SIGINT:
        # a stop asked for: the frames read so far are the capture, whole, with a trailer saying
        # so (README exit codes: 130, "a replay keeps what it read"); never a torn file
        assert rc == 130, err
        one_line_error(err, "stop_reason signal")
        assert not temps(folder)
        from pixart_cli.formats.capture import read_capture

        status, _ = read_capture(folder / w.out)
        assert status.complete and status.trailer is not None
        assert status.trailer.stop_reason == "signal"
    else:
        assert without_temps(snapshot(folder)) == before
    res = run(w.argv(inp, folder / w.out))
    assert res.returncode == 0, res.stderr
    _check_output(w, folder / w.out)


# --------------------------------------------------------------------------------------------------
# special outputs: one rule for all


@pytest.mark.parametrize("name", _params(fast={"job", "export-json"}))
def test_symlink_output_replaces_its_target(name: str, inp: Path, tmp_path: Path,
                                            export_names: dict[str, list[str]]) -> None:
    """-o a symlink: the link stays, its target is replaced (atomically) with the new output."""
    w = WRITERS[name]
    real = tmp_path / "real"
    real.mkdir()
    _previous(w, real, export_names)
    link = tmp_path / "o"
    link.mkdir()
    target = real / w.out
    (link / w.out).symlink_to(target)
    res = run(w.argv(inp, link / w.out))
    assert res.returncode == 0, res.stderr
    assert (link / w.out).is_symlink() and os.readlink(link / w.out) == str(target)
    _check_output(w, link / w.out)   # read through the link: the target holds the new output
    assert not temps(tmp_path)


@pytest.mark.parametrize("name", _stream_writers())
def test_fifo_output_is_streamed_into(name: str, inp: Path, tmp_path: Path) -> None:
    """-o a FIFO: the output goes through the pipe (the same bytes a file gets, but provenance
    naming the path); the FIFO stays a FIFO."""
    w = WRITERS[name]
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = read_in_background(fifo, got)
    res = run(w.argv(inp, fifo))
    reader.join(60)
    assert res.returncode == 0, res.stderr
    assert stat.S_ISFIFO(fifo.lstat().st_mode)
    assert got and len(got[0]) > 100
    if w.validates:
        (tmp_path / w.out).write_bytes(got[0])
        _check_output(w, tmp_path / w.out)
    assert not temps(tmp_path)


@pytest.mark.parametrize("name", _stream_writers())
def test_null_device_output_is_not_replaced(name: str, inp: Path, tmp_path: Path) -> None:
    """-o a character device (a private copy of /dev/null, so a bug cannot replace the real one):
    written into, exit 0, still a character device."""
    dev = tmp_path / "null"
    try:
        os.mknod(dev, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    except (PermissionError, OSError):
        pytest.skip(ENVIRONMENT_SKIP + "cannot make a device node here")
    res = run(WRITERS[name].argv(inp, dev))
    assert res.returncode == 0, res.stderr
    assert stat.S_ISCHR(dev.lstat().st_mode)
    assert not temps(tmp_path)


@pytest.mark.parametrize("name", _stream_writers())
def test_dash_output_is_stdout(name: str, inp: Path, tmp_path: Path) -> None:
    w = WRITERS[name]
    res = subprocess.run(w.argv(inp, "-"), capture_output=True, cwd=tmp_path, timeout=300)
    assert res.returncode == 0, res.stderr
    assert len(res.stdout) > 100 and not list(tmp_path.iterdir())


@pytest.mark.parametrize("name", _params([n for n, w in WRITERS.items() if not w.streams], fast={"job"}))
def test_writers_of_several_files_refuse_a_stream(name: str, inp: Path, tmp_path: Path) -> None:
    """job and export write files beside or inside their output: a device is refused (job: usage
    error 2; export: not a directory, 1), nothing written beside it."""
    w = WRITERS[name]
    dev = tmp_path / "null"
    try:
        os.mknod(dev, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    except (PermissionError, OSError):
        pytest.skip(ENVIRONMENT_SKIP + "cannot make a device node here")
    res = run(w.argv(inp, dev))
    assert res.returncode in (1, 2), res.stderr
    one_line_error(res.stderr)
    assert stat.S_ISCHR(dev.lstat().st_mode)
    assert [p.name for p in tmp_path.iterdir()] == ["null"]


# --------------------------------------------------------------------------------------------------
# the job's files switch together


@slow
def test_job_set_switches_together(inp: Path, tmp_path: Path) -> None:
    """SIGKILL while the first file of the job's set is being written and once all are written
    (not yet renamed): job.json and its data files stay the old ones, each byte; the next run
    leaves exactly the new set, which solves."""
    w = WRITERS["job"]
    folder = tmp_path / "o"
    folder.mkdir()
    _previous(w, folder, {})
    before = snapshot(folder)
    for moment in ("tmp", "set"):
        mark = tmp_path / f"mark-{moment}"
        rc, _ = run_killed(w.argv(inp, folder / w.out), signal.SIGKILL, mark.exists,
                           env={HOOK: f"{moment}:120", MARK: str(mark)})
        assert rc == -signal.SIGKILL
        assert without_temps(snapshot(folder)) == before, moment
    res = run(w.argv(inp, folder / w.out))
    assert res.returncode == 0, res.stderr
    names = sorted(without_temps(snapshot(folder)))
    assert names == sorted((w.out, *w.members))
    res = run([PIXART, "-q", "solve", str(folder / "job.json"), "-o", str(tmp_path / "r.json")])
    assert res.returncode == 0, res.stderr


# --------------------------------------------------------------------------------------------------
# nightly


NIGHTLY = """{"schema_version": "pixart.nightly/1", "rig": "rig.json",
 "source": {"log_dir": "logs", "pattern": "*.log*"}, "output": "cal",
 "gates": {"max_rms_px": 1.0, "min_observations": 10}, "export_formats": ["json"], "report": false}
"""


@pytest.fixture(scope="module")
def night(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A nightly store with one accepted night (the sample log), to copy per test."""
    d = tmp_path_factory.mktemp("night")
    (d / "logs").mkdir()
    shutil.copy(SAMPLES / "capture.log.gz", d / "logs" / "capture.log.gz")
    shutil.copy(SAMPLES / "rig.json", d / "rig.json")
    (d / "nightly.json").write_text(NIGHTLY)
    res = run([PIXART, "-q", "nightly", "--config", str(d / "nightly.json")])
    assert res.returncode == 0, res.stderr
    return d


def _store(night: Path, tmp_path: Path, into: Path | None = None) -> Path:
    d = tmp_path / "n"
    shutil.copytree(night, d, symlinks=True)
    if into is not None:   # the output folder on another filesystem
        shutil.copytree(d / "cal", into, symlinks=True, dirs_exist_ok=True)
        shutil.rmtree(d / "cal")
        (d / "cal").symlink_to(into)
    return d


def _history(d: Path) -> list[dict[str, object]]:
    import json

    return [json.loads(ln) for ln in (d / "cal" / "history.jsonl").read_text().splitlines() if ln]


def _nightly(d: Path, *extra: str) -> list[str]:
    return [PIXART, "-q", "nightly", "--config", str(d / "nightly.json"), "--force", *extra]


def _same_store(d: Path, before: dict[str, object], history_lines: int) -> None:
    """current, the earlier run and the earlier history lines are as they were; no partial run."""
    after = snapshot(d / "cal")
    keep = {k: v for k, v in before.items() if k != "history.jsonl" and k != "nightly.lock"}
    assert {k: after.get(k) for k in keep} == keep
    assert not [k for k in after if k.endswith(".partial")], sorted(after)
    hist = _history(d)
    assert len(hist) == history_lines + 1
    assert hist[-1]["verdict"] == "failed" and hist[-1]["run_dir"] is None


@slow
def test_nightly_file_size_limit_names_the_real_failure(night: Path, tmp_path: Path) -> None:
    """A 1 MB file-size limit: raw.json (13 MB) cannot be written; the error and the history line
    say so (not 'cannot append history'), current and the earlier run are untouched."""
    d = _store(night, tmp_path)
    before = snapshot(d / "cal")
    res = run(_nightly(d), preexec=_limit_fsize(1 << 20))
    assert res.returncode == 1, res.stderr
    one_line_error(res.stderr, "raw.json", "File too large")
    _same_store(d, before, 1)
    assert "raw.json" in str(_history(d)[-1]["reason"])


@slow
def test_nightly_disk_filled_mid_run_names_the_real_failure(night: Path, tmp_path: Path) -> None:
    """The disk fills up right after the capture: the run's first failed write is the reason, the
    unpublishable run is removed (no .partial, the history names no folder), current untouched."""
    with full_tmpfs(tmp_path / "disk", "64m") as filler:
        d = _store(night, tmp_path, into=filler.parent / "cal")
        before = snapshot(d / "cal")
        proc = subprocess.Popen(_nightly(d), stderr=subprocess.PIPE, text=True,
                                env={**os.environ, "PIXART_NIGHTLY_HOOK": "after_capture:sleep:3"})
        runs = d / "cal" / "runs"
        deadline = time.monotonic() + 120
        while not any((p / "raw.json").exists() for p in runs.glob(".*.partial")):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.01)
        fill(filler)
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 1, err
        line = one_line_error(err, "No space left")
        assert "cannot append" not in line.split(";")[0]
        _same_store(d, before, 1)


@slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_nightly_killed_mid_write(sig: signal.Signals, night: Path, tmp_path: Path) -> None:
    """Killed while it writes blinks.json: current and the earlier run untouched; SIGINT removes
    the run folder and says 'interrupted' (exit 130); after SIGKILL the next run succeeds and the
    left .partial folder is not taken for a run."""
    d = _store(night, tmp_path)
    before = snapshot(d / "cal")
    runs = d / "cal" / "runs"
    mark = tmp_path / "mark"
    rc, err = run_killed(_nightly(d), sig, mark.exists, env={HOOK: "tmp:120", MARK: str(mark)})
    assert any(temps(p) for p in runs.glob(".*.partial")) or sig == signal.SIGINT
    if sig == signal.SIGINT:
        assert rc == 130, err
        one_line_error(err, "interrupted")
        _same_store(d, before, 1)
        return
    after = snapshot(d / "cal")
    assert {k: after.get(k) for k in before if k not in ("history.jsonl", "nightly.lock")} == \
        {k: v for k, v in before.items() if k not in ("history.jsonl", "nightly.lock")}
    res = run(_nightly(d))
    assert res.returncode == 0, res.stderr
    hist = _history(d)
    assert hist[-1]["verdict"] == "accepted" and ".partial" not in str(hist[-1]["run_dir"])
    assert os.readlink(d / "cal" / "current") == hist[-1]["run_dir"]


# --------------------------------------------------------------------------------------------------
# track (its own pose writer follows the same rule)


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short simulated drive (one robot) and its true calibration."""
    from pixart_cli import io
    from pixart_cli.models.truth import Truth
    from tests.test_track_sim import true_calib

    d = tmp_path_factory.mktemp("drive")
    res = run([PIXART, "-q", "simulate", "--preset", "ceiling4", "--out", str(d / "sim"), "--presses", "0",
               "--robots", "1", "--duration-s", "2", "--seed", "9"])
    assert res.returncode == 0, res.stderr
    io.write_model(d / "calib.json", true_calib(io.read_model(d / "sim" / "truth.json", Truth)))
    return d


def _track(d: Path, out: Path | str) -> list[str]:
    return [PIXART, "-q", "track", "--rig", str(d / "sim" / "rig.json"), "--from-log",
            str(d / "sim" / "capture.log"), "--calib", str(d / "calib.json"), "-o", str(out)]


@slow
@pytest.mark.parametrize("case", ["file-size-limit", "symlink", "fifo", "device"])
def test_track_output_follows_the_rule(case: str, drive: Path, tmp_path: Path) -> None:
    out = tmp_path / "tracks.jsonl"
    if case == "file-size-limit":
        out.write_bytes(SENTINEL)
        res = run(_track(drive, out), preexec=_limit_fsize(512))
        assert res.returncode == 1, res.stderr
        one_line_error(res.stderr, "File too large")
        assert out.read_bytes() == SENTINEL and not temps(tmp_path)
        return
    if case == "symlink":
        real = tmp_path / "real.jsonl"
        real.write_bytes(SENTINEL)
        out.symlink_to(real)
        res = run(_track(drive, out))
        assert res.returncode == 0, res.stderr
        assert out.is_symlink() and real.read_bytes() != SENTINEL and real.read_bytes().count(b"\n") > 10
    elif case == "fifo":
        os.mkfifo(out)
        got: list[bytes] = []
        reader = read_in_background(out, got)
        res = run(_track(drive, out))
        reader.join(60)
        assert res.returncode == 0, res.stderr
        assert stat.S_ISFIFO(out.lstat().st_mode) and got and got[0].count(b"\n") > 10
    else:
        try:
            os.mknod(out, stat.S_IFCHR | 0o666, os.makedev(1, 3))
        except (PermissionError, OSError):
            pytest.skip(ENVIRONMENT_SKIP + "cannot make a device node here")
        res = run(_track(drive, out))
        assert res.returncode == 0, res.stderr
        assert stat.S_ISCHR(out.lstat().st_mode)
    assert not temps(tmp_path)
