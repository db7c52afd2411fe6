"""The night folders ``python -m bench.bench_commands --night DIR`` takes (bench/bench_commands.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench.bench_commands import night_files


def test_a_simulated_night_is_its_rig_and_capture_log(tmp_path: Path) -> None:
    (tmp_path / "rig.json").write_text("{}")
    (tmp_path / "capture.log").write_text("")
    (tmp_path / "truth.json").write_text("{}")
    (tmp_path / "other.asc").write_text("")   # capture.log wins over other logs
    assert night_files(tmp_path) == (tmp_path / "rig.json", tmp_path / "capture.log")


def test_a_night_with_one_log_of_another_format(tmp_path: Path) -> None:
    (tmp_path / "rig.json").write_text("{}")
    (tmp_path / "lab.blf").write_bytes(b"")
    (tmp_path / "notes.txt").write_text("not a log")
    (tmp_path / "truth.json.gz").write_bytes(b"")
    assert night_files(tmp_path) == (tmp_path / "rig.json", tmp_path / "lab.blf")


def test_the_samples_gzipped_log_is_a_nights(tmp_path: Path) -> None:
    (tmp_path / "rig.json").write_text("{}")
    (tmp_path / "capture.log.gz").write_bytes(b"")
    (tmp_path / "old.asc").write_text("")
    assert night_files(tmp_path) == (tmp_path / "rig.json", tmp_path / "capture.log.gz")


@pytest.mark.parametrize("files, message", [
    (["capture.log"], "no rig.json"),
    (["rig.json"], "found 0"),
    (["rig.json", "a.asc", "b.log.gz"], "found 2: a.asc, b.log.gz"),
    (["rig.json", "notes.txt"], "found 0"),
])
def test_a_folder_that_is_not_one_night_is_named(tmp_path: Path, files: list[str], message: str) -> None:
    for f in files:
        (tmp_path / f).write_text("")
    with pytest.raises(SystemExit, match=message) as exc:
        night_files(tmp_path)
    assert str(tmp_path) in str(exc.value)
