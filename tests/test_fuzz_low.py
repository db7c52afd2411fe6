"""Findings of issue 12's fuzzing (Low and the path ones of High) about results: a duplicated camera
name or id is refused by validation and by export (nothing overwritten); ``export -f visgeom`` copies
no file a hostile result names outside the job's folder (``../../etc/passwd``, ``/etc/passwd``, a
symlink out, ``/dev/zero``); ``report`` opens the residuals sidecar only beside the result, a regular
file within io.MAX_REFERENCED_BYTES."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import pytest

from pixart_cli import io
from pixart_cli.errors import InvalidInput
from pixart_cli.export import stage as export
from pixart_cli.models.result import Result
from tests.conftest import SAMPLES, run_cli
from tests.result_factory import make_result

OUT = SAMPLES / "out"


def _result() -> dict[str, Any]:
    data: dict[str, Any] = json.loads((OUT / "result.json").read_text())
    return data


def _errors(output: str) -> list[str]:
    return [ln for ln in output.splitlines() if ": error: " in ln]


def _files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file()) if folder.exists() else []


# --- duplicated camera names / ids ------------------------------------------------------------

@pytest.mark.parametrize("key", ["name", "camera_id"])
def test_duplicate_camera_is_refused_by_validate_and_export(tmp_path: Path, key: str) -> None:
    res = _result()
    res["cameras"][2][key] = res["cameras"][0][key]
    path = tmp_path / "result.json"
    path.write_text(json.dumps(res))
    dup = repr(res["cameras"][0][key])
    out = run_cli(["validate", path], expect=3)
    [line] = _errors(out.output)
    assert "cameras[0] and cameras[2]" in line and dup in line and key in line
    for fmt in ("opencv", "ros", "pixart-ros", "all"):
        out = run_cli(["export", path, "-f", fmt, "-o", tmp_path / fmt], expect=3)
        [line] = _errors(out.output)
        assert dup in line
        assert _files(tmp_path / fmt) == []


def test_camera_names_that_make_one_file_name_are_refused_at_export(tmp_path: Path) -> None:
    """'cam/00' and 'cam_00' are different names but one file (cam_00.yaml): before, the second
    camera's file silently replaced the first's (8 files for 4 cameras)."""
    res = _result()
    res["cameras"][0]["name"], res["cameras"][1]["name"] = "cam_00", "cam/00"
    path = tmp_path / "result.json"
    path.write_text(json.dumps(res))
    run_cli(["validate", path])   # valid names; the collision is the exporters' file naming
    for fmt in ("opencv", "ros", "all"):
        out = run_cli(["export", path, "-f", fmt, "-o", tmp_path / fmt], expect=3)
        [line] = _errors(out.output)
        assert "'cam_00'" in line and "'cam/00'" in line and "overwrite" in line
        assert _files(tmp_path / fmt) == []
    result = make_result(("pinhole", "pinhole"))   # built in memory, past validation
    result.cameras[1].name = result.cameras[0].name
    with pytest.raises(InvalidInput, match="same file name"):
        export.run(result, "opencv", tmp_path / "mem")


# --- export -f visgeom and paths a result names -----------------------------------------------

def _job_folder(tmp_path: Path) -> Path:
    """A job folder (the samples' job and data files) beside which the result is written."""
    job = tmp_path / "night" / "job"
    job.mkdir(parents=True)
    for f in [OUT / "job.json", *OUT.glob("job_data*.json")]:
        shutil.copy(f, job / f.name)
    return job


def _hostile(tmp_path: Path, data_file: str | None = None, inputs: list[dict[str, Any]] | None = None
             ) -> Path:
    res = _result()
    if data_file is not None:
        for b in res["job"]["data"]:
            b["data_file"] = data_file
    if inputs is not None:
        res["provenance"]["inputs"] = inputs
    path = tmp_path / "night" / "result.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res))
    return path


def test_visgeom_copies_data_files_beside_the_job(tmp_path: Path) -> None:
    """The legitimate case still works: an input that is the job (its blocks name the data
    files) leads to them, and they are copied unchanged."""
    job = _job_folder(tmp_path)
    path = _hostile(tmp_path, inputs=[{"path": str(job / "job.json"), "sha256": None}])
    run_cli(["export", path, "-f", "visgeom", "-o", tmp_path / "vg"])
    assert json.loads((tmp_path / "vg" / "job_data.json").read_text()) == json.loads(
        (job / "job_data.json").read_text())


@pytest.mark.parametrize("ref", ["../../etc/passwd", "/etc/passwd", "/dev/zero", "a/../../x.json"])
def test_visgeom_refuses_a_data_file_outside_the_job(tmp_path: Path, ref: str) -> None:
    job = _job_folder(tmp_path)
    path = _hostile(tmp_path, data_file=ref, inputs=[{"path": str(job / "job.json"), "sha256": None}])
    out = run_cli(["export", path, "-f", "visgeom", "-o", tmp_path / "vg"], expect=3)
    [line] = _errors(out.output)
    assert "data_file" in line and repr(ref) in line
    assert _files(tmp_path / "vg") == []


@pytest.mark.parametrize("target", ["/etc/passwd", "/dev/zero", "outside"])
def test_visgeom_refuses_a_symlink_out_of_the_job_folder(tmp_path: Path, target: str) -> None:
    job = _job_folder(tmp_path)
    outside = tmp_path / "outside.json"
    shutil.copy(OUT / "job_data.json", outside)
    (job / "job_data.json").unlink()
    (job / "job_data.json").symlink_to(outside if target == "outside" else target)
    path = _hostile(tmp_path, inputs=[{"path": str(job / "job.json"), "sha256": None}])
    out = run_cli(["export", path, "-f", "visgeom", "-o", tmp_path / "vg"], expect=3)
    [line] = _errors(out.output)
    assert "job_data.json" in line and ("outside" in line or "not a regular file" in line)
    assert _files(tmp_path / "vg") == []


@pytest.mark.parametrize("inp", ["/etc/passwd", "../../../../../etc/passwd", "/dev/zero", "fifo"])
def test_visgeom_takes_nothing_from_an_input_that_is_not_the_job(tmp_path: Path, inp: str) -> None:
    """provenance.inputs[].path naming a system file (its name as the data file, a wrong hash) or a
    device or FIFO is not the job: nothing is read from it (no hang on /dev/zero or a FIFO), the data
    file is reported not found, the export is the job alone."""
    name = Path(inp).name
    if inp == "fifo":
        os.mkfifo(tmp_path / "fifo")
        inp = str(tmp_path / "fifo")
    path = _hostile(tmp_path, data_file=name, inputs=[{"path": inp, "sha256": "0" * 64}])
    out = run_cli(["export", path, "-f", "visgeom", "-o", tmp_path / "vg"])
    assert "not found beside the solved job" in out.output
    assert [p.name for p in _files(tmp_path / "vg")] == ["job.json"]


# --- report: the residuals sidecar -------------------------------------------------------------

def _with_sidecar(tmp_path: Path) -> Path:
    res = _result()
    res["residuals"], res["residuals_file"] = None, "side.json"
    path = tmp_path / "result.json"
    path.write_text(json.dumps(res))
    return path


@pytest.mark.parametrize("kind", ["symlink_passwd", "symlink_zero", "fifo", "sparse_big", "dir"])
def test_report_opens_only_a_regular_sidecar_within_the_cap(tmp_path: Path, kind: str) -> None:
    """A sidecar that is a symlink out (/etc/passwd, /dev/zero), a FIFO, a folder or larger than
    io.MAX_REFERENCED_BYTES (a sparse file: nothing is read) is exit 3 naming residuals_file,
    at once and without echoing its content."""
    path = _with_sidecar(tmp_path)
    side = tmp_path / "side.json"
    if kind == "symlink_passwd":
        side.symlink_to("/etc/passwd")
    elif kind == "symlink_zero":
        side.symlink_to("/dev/zero")
    elif kind == "fifo":
        os.mkfifo(side)
    elif kind == "dir":
        side.mkdir()
    else:
        with open(side, "wb") as fh:
            fh.truncate(io.MAX_REFERENCED_BYTES + 1)
    out = run_cli(["report", path, "-o", tmp_path / "r.html"], expect=3)
    [line] = _errors(out.output)
    assert "residuals_file" in line and "side.json" in line
    assert "root:" not in out.output
    assert not (tmp_path / "r.html").exists()


def test_report_reads_a_sidecar_beside_the_result(tmp_path: Path) -> None:
    """The ordinary sidecar is read (the report lists the residuals), a missing one is a warning."""
    path = _with_sidecar(tmp_path)
    rows = _result()["residuals"]
    assert rows, "the samples' result embeds its residuals"
    (tmp_path / "side.json").write_text(json.dumps(rows))
    from pixart_cli.report.stage import attach_residuals

    res = io.read_model(path, Result)
    assert attach_residuals(res, str(path)).residuals == io.read_model(OUT / "result.json", Result).residuals
    (tmp_path / "side.json").unlink()
    out = run_cli(["report", path, "-o", tmp_path / "r.html"])
    assert "not found" in out.output


# --- capture --from-log: every python-can format, mutated -------------------------------------

FORMAT_WRITERS = {"asc": "ASCWriter", "trc": "TRCWriter", "csv": "CSVWriter", "log": "CanutilsLogWriter",
                  "blf": "BLFWriter"}
N_FUZZ = int(os.environ.get("PIXART_FUZZ_EXAMPLES", "15"))


@pytest.mark.parametrize("suffix", sorted(FORMAT_WRITERS))
def test_capture_reads_mutated_python_can_logs(tmp_path: Path, suffix: str) -> None:
    """A log written by python-can's own writer for each format it reads, mutated by hypothesis (a
    byte replaced, the file cut, a junk line inserted; canutils also through python-can's reader):
    exit 0 or 3 only, one error line at most, never an internal error; a file written is a valid
    capture whose frames are at most the messages written, and a cut BLF is never called
    complete ('end')."""
    import can
    from click.testing import CliRunner
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    from pixart_cli.cli import cli
    from pixart_cli.formats.capture import read_capture
    from pixart_cli.testing.fake_slcan import sequence_frame

    src = tmp_path / f"src.{suffix}"
    writer = getattr(can, FORMAT_WRITERS[suffix])(str(src))
    for k in range(600):
        cid, data = sequence_frame(k)
        writer.on_message_received(can.Message(timestamp=1_700_000_000 + k * 1e-3, arbitration_id=cid,
                                               is_extended_id=False, data=data, channel=0))
    writer.stop()
    raw = src.read_bytes()
    case = tmp_path / f"case.{suffix}"
    out = tmp_path / "raw.json"
    opts = [["--format", "canutils"], []] if suffix == "log" else [[]]

    @settings(max_examples=N_FUZZ, deadline=None, derandomize="PIXART_FUZZ_EXAMPLES" not in os.environ,
              suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
    @given(st.integers(0, len(raw) - 1), st.sampled_from(["truncate", "flip", "line"]),
           st.binary(min_size=1, max_size=40), st.sampled_from(range(len(opts))))
    def check(at: int, how: str, junk: bytes, opt: int) -> None:
        if how == "truncate":
            data = raw[:at]
        elif how == "flip":
            data = raw[:at] + junk[:1] + raw[at + 1:]
        else:
            data = raw[:at] + b"\n" + junk.replace(b"\n", b" ") + b"\n" + raw[at:]
        case.write_bytes(data)
        if out.exists():
            out.unlink()
        res = CliRunner().invoke(cli, ["capture", *opts[opt], "--from-log", str(case), "-o", str(out)],
                                 catch_exceptions=False)
        assert res.exit_code in (0, 3), res.output
        assert "internal error" not in res.output and "Traceback" not in res.output, res.output
        assert len(_errors(res.output)) == (res.exit_code != 0), res.output
        if res.exit_code == 0:
            status, _ = read_capture(out)
            assert status.complete and status.trailer is not None
            assert status.trailer.frames <= 600
            if suffix == "blf" and how == "truncate":
                assert status.trailer.stop_reason == "truncated", status.trailer

    check()
