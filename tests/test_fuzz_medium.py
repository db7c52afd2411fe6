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
