"""Golden files: the pipeline on the bundled sample capture reproduces samples/out/.

`make samples` regenerates samples/out/; this test fails when a code change alters a stage's output
without the samples being regenerated (or when a stage stops being deterministic).
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import orjson
import pytest

from tests.conftest import SAMPLES, run_cli

GOLDEN = SAMPLES / "out"

pytestmark = pytest.mark.skipif(not (GOLDEN / "sets.json").exists(), reason="samples/out not generated")


def _load(path: Path) -> Any:
    return orjson.loads(path.read_bytes())


def _strip(obj: Any, keys: set[str]) -> Any:
    """Drop provenance-like keys (paths, hashes, times) recursively."""
    if isinstance(obj, dict):
        return {k: _strip(v, keys) for k, v in obj.items() if k not in keys}
    if isinstance(obj, list):
        return [_strip(v, keys) for v in obj]
    return obj


@pytest.fixture(scope="module")
def rerun(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Capture, filter and merge the sample log again, from inside a copy of samples/."""
    work = tmp_path_factory.mktemp("golden")
    for name in ("rig.json", "capture.log.gz"):
        shutil.copy(SAMPLES / name, work / name)
    out = work / "out"
    rig = str(work / "rig.json")
    run_cli(["capture", "--rig", rig, "--from-log", str(work / "capture.log.gz"), "-o", str(out / "raw.json")])
    run_cli(["filter", str(out / "raw.json"), "--rig", rig, "-o", str(out / "blinks.json")])
    run_cli(["merge", str(out / "blinks.json"), "--rig", rig, "-o", str(out / "sets.json")])
    run_cli(["job", "--rig", rig, str(out / "sets.json"), "-o", str(out / "job.json")])
    return out


PROVENANCE = {"source", "sources", "sha256", "path"}


def test_blinks_match_golden(rerun: Path) -> None:
    got = _strip(_load(rerun / "blinks.json"), PROVENANCE)
    want = _strip(_load(GOLDEN / "blinks.json"), PROVENANCE)
    assert got["blinks"] == want["blinks"]
    assert got == want


def test_sets_match_golden(rerun: Path) -> None:
    got = _strip(_load(rerun / "sets.json"), PROVENANCE)
    want = _strip(_load(GOLDEN / "sets.json"), PROVENANCE)
    assert got["observations"] == want["observations"]
    assert got == want


def test_job_data_match_golden(rerun: Path) -> None:
    assert _load(rerun / "job_data.json") == _load(GOLDEN / "job_data.json")


def test_result_matches_golden(rerun: Path) -> None:
    """The solve is deterministic: same cameras to 1e-9 relative, same verdict and RMS."""
    run_cli(["solve", str(rerun / "job.json"), "-o", str(rerun / "result.json"), "--max-rms", "1.0"])
    got, want = _load(rerun / "result.json"), _load(GOLDEN / "result.json")
    assert got["verdict"]["status"] == want["verdict"]["status"]
    assert got["rms_px"] == pytest.approx(want["rms_px"], rel=1e-9)
    for cg, cw in zip(got["cameras"], want["cameras"], strict=True):
        assert cg["name"] == cw["name"]
        assert cg["values"] == pytest.approx(cw["values"], rel=1e-9)
        assert sum(cg["T_ref_cam"], []) == pytest.approx(sum(cw["T_ref_cam"], []), rel=1e-9, abs=1e-12)
