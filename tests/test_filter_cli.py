"""``pixart filter`` and ``pixart merge`` through the CLI: outputs, summary lines, exit codes."""

from __future__ import annotations

from pathlib import Path

from pixart_cli import io
from pixart_cli.models.blinks import Blinks
from pixart_cli.models.rig import Rig
from pixart_cli.models.sets import Sets
from tests.conftest import run_cli
from tests.synth_capture import Blob, Scene, write_capture

BOARD = [(300.0, 300.0), (360.0, 300.0), (360.0, 330.0), (300.0, 330.0)]


def _capture(tmp_path: Path, rig_path: Path, scene: Scene, name: str = "raw.json") -> Path:
    rig = io.read_model(rig_path, Rig)
    path = tmp_path / name
    write_capture(path, rig, scene, 5.0)
    return path


def _two_presses(rig_path: Path) -> Scene:
    rig = io.read_model(rig_path, Rig)
    scene = Scene(blobs=[Blob(3, 0.0, 5.0, 700, 500)])
    scene.press(rig, 1.0, {0: BOARD, 1: [(u + 300, v) for u, v in BOARD]})
    scene.press(rig, 3.0, {0: BOARD[:3] + [None], 2: [(u, v + 200) for u, v in BOARD]})
    return scene


def test_filter_then_merge(tmp_path: Path, sample_rig_path: Path) -> None:
    raw = _capture(tmp_path, sample_rig_path, _two_presses(sample_rig_path))
    out = tmp_path / "blinks.json"
    res = run_cli(["filter", raw, "--rig", sample_rig_path, "-o", out, "--gate-px", "5",
                   "--param", "spread_prior_dof=10"])
    assert "filter: 15 blinks" in res.output and "long 1" in res.output
    blinks = io.read_model(out, Blinks)
    assert blinks.session == "raw" and blinks.params["gate_px"] == 5.0
    assert blinks.params["spread_prior_dof"] == 10.0
    assert blinks.params["min_samples"] == 5 and blinks.params["max_samples"] == 17
    sets_path = tmp_path / "sets.json"
    res = run_cli(["-v", "merge", out, "--rig", sample_rig_path, "-o", sets_path])
    assert "merge: 2 presses, 3 complete + 1 partial" in res.output
    assert "cam00-cam01" in res.output  # the -v pair table
    sets = io.read_model(sets_path, Sets)
    assert sets.sources[0].path == str(out)
    assert [o.complete for o in sets.observations] == [True, True, False, True]


def test_bad_inputs_exit_with_one_line(tmp_path: Path, sample_rig_path: Path) -> None:
    out = tmp_path / "out.json"
    empty = tmp_path / "empty.json"
    empty.write_text("")
    res = run_cli(["filter", empty, "--rig", sample_rig_path, "-o", out], expect=3)
    assert "empty file" in res.output and res.output.count("\n") == 1
    # a rig file is not a capture (indented: not JSON Lines; one line: no line type)
    res = run_cli(["filter", sample_rig_path, "--rig", sample_rig_path, "-o", out], expect=3)
    assert "not a capture file" in res.output and "whole-document JSON" in res.output
    one_line = tmp_path / "rig1.json"
    one_line.write_bytes(io.dump_json(io.read_json(sample_rig_path)).replace(b"\n", b"") + b"\n")
    res = run_cli(["filter", one_line, "--rig", sample_rig_path, "-o", out], expect=3)
    assert "expected a capture (pixart.capture/1 JSON Lines" in res.output and "pixart.rig/1" in res.output
    # a capture whose only blob is static: no blink
    raw = _capture(tmp_path, sample_rig_path, Scene(blobs=[Blob(0, 0.0, 5.0, 100, 100)]))
    res = run_cli(["filter", raw, "--rig", sample_rig_path, "-o", out], expect=1)
    assert "no blinks found" in res.output and "long 1" in res.output
    assert not out.exists()
    # a chunk whose points are not numbers
    lines = raw.read_bytes().splitlines()
    bad = tmp_path / "bad.json"
    bad.write_bytes(b"\n".join([lines[0], lines[1].replace(b'"xa":[', b'"xa":["x",', 1)
                               .replace(b'"t_s":[', b'"t_s":[0,', 1)
                               .replace(b'"can_id":[', b'"can_id":[0,', 1)
                               .replace(b'"dlc":[', b'"dlc":[0,', 1)
                               .replace(b'"data":[', b'"data":["",', 1)
                               .replace(b'"camera_id":[', b'"camera_id":[0,', 1)
                               .replace(b'"slot":[', b'"slot":[0,', 1)
                               .replace(b'"ya":[', b'"ya":[1,', 1)
                               .replace(b'"xb":[', b'"xb":[null,', 1)
                               .replace(b'"yb":[', b'"yb":[null,', 1)]) + b"\n")
    res = run_cli(["filter", bad, "--rig", sample_rig_path, "-o", out], expect=3)
    assert "line 2: xa[0]: expected an integer pixel 0..65535 or null, got 'x'" in res.output
    # a capture is not a blinks file
    res = run_cli(["merge", raw, "--rig", sample_rig_path, "-o", out], expect=3)
    assert str(raw) in res.output
    run_cli(["filter", raw, "--rig", sample_rig_path, "-o", out, "--gate-px", "0"], expect=2)
    res = run_cli(["filter", raw, "--rig", sample_rig_path, "-o", out, "--param", "nope=1"],
                  expect=2)
    assert "quantum_px" in res.output
    res = run_cli(["filter", raw, "--rig", sample_rig_path, "-o", out, "--param",
                   "quantum_px=-1"], expect=2)
    assert "quantum_px" in res.output


def test_merge_several_sessions(tmp_path: Path, sample_rig_path: Path) -> None:
    files = []
    for name in ("monday", "tuesday"):
        raw = _capture(tmp_path, sample_rig_path, _two_presses(sample_rig_path), f"{name}.json")
        files.append(tmp_path / f"{name}.blinks.json")
        run_cli(["-q", "filter", raw, "--rig", sample_rig_path, "-o", files[-1]])
    out = tmp_path / "sets.json"
    res = run_cli(["merge", *files, "--rig", sample_rig_path, "-o", out])
    assert "4 presses" in res.output
    sets = io.read_model(out, Sets)
    assert [p.session for p in sets.presses] == ["monday", "monday", "tuesday", "tuesday"]
    assert sets.summary["cameras"]["cam00"]["complete"] == 2
    assert sets.summary["pairs"]["cam00-cam01"] == 2
