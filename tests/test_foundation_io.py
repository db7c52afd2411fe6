"""io: atomic writes never damage what is on disk; stdin/stdout; gzip; schemas are fresh."""

from __future__ import annotations

import gzip
import os
from pathlib import Path

import orjson
import pytest

from pixart_cli import io
from pixart_cli.errors import InvalidInput, RuntimeFailure
from pixart_cli.models.rig import Rig
from pixart_cli.schemas import render_all
from tests.conftest import ROOT, SAMPLES, run_cli


def test_write_is_atomic_and_leaves_no_temp(tmp_path: Path) -> None:
    target = tmp_path / "out.json"
    io.write_json(target, {"a": 1})
    io.write_json(target, {"a": 2})
    assert orjson.loads(target.read_bytes()) == {"a": 2}
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]


def test_failed_serialisation_keeps_old_file(tmp_path: Path) -> None:
    target = tmp_path / "out.json"
    io.write_json(target, {"good": True})

    class Boom:
        pass

    with pytest.raises(TypeError):
        io.write_json(target, {"bad": Boom()})
    assert orjson.loads(target.read_bytes()) == {"good": True}
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]


def test_unwritable_directory_is_runtime_failure(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(RuntimeFailure, match="cannot write"):
        io.write_json(blocker / "sub" / "out.json", {})
    with pytest.raises(RuntimeFailure):
        io.check_writable(blocker / "sub" / "out.json")


def test_gzip_input_is_read_transparently(tmp_path: Path) -> None:
    path = tmp_path / "rig.json.gz"
    path.write_bytes(gzip.compress((SAMPLES / "rig.json").read_bytes()))
    rig = io.read_model(path, Rig)
    assert len(rig.cameras) == 4


def test_missing_file_names_it(tmp_path: Path) -> None:
    with pytest.raises(InvalidInput, match=r"nope\.json: no such file"):
        io.read_model(tmp_path / "nope.json", Rig)


def test_round_trip_is_deterministic(tmp_path: Path) -> None:
    rig = io.read_model(SAMPLES / "rig.json", Rig)
    io.write_model(tmp_path / "a.json", rig)
    io.write_model(tmp_path / "b.json", io.read_model(tmp_path / "a.json", Rig))
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()


def test_validate_reads_stdin() -> None:
    result = run_cli(["validate", "-"], input=(SAMPLES / "rig.json").read_text())
    assert "valid pixart.rig/1" in result.output


def test_committed_schemas_are_fresh() -> None:
    rendered = render_all()
    committed = {p.name: p.read_bytes() for p in (ROOT / "schemas").glob("*.schema.json")}
    stale = sorted(n for n in rendered if committed.get(n) != rendered[n])
    extra = sorted(set(committed) - set(rendered))
    assert not stale and not extra, f"run `make schemas`: stale {stale}, extra {extra}"


def test_schemas_accept_the_sample_rig() -> None:
    import jsonschema

    schema = orjson.loads((ROOT / "schemas" / "rig.v1.schema.json").read_bytes())
    instance = orjson.loads((SAMPLES / "rig.json").read_bytes())
    jsonschema.validate(instance, schema)
    bad = dict(instance, colour="red")
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, schema)


def test_atomic_write_keeps_normal_permissions(tmp_path: Path) -> None:
    target = tmp_path / "out.json"
    io.write_json(target, {"a": 1})
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask
    target.chmod(0o640)
    io.write_json(target, {"a": 2})
    assert target.stat().st_mode & 0o777 == 0o640


def test_wrong_kind_of_file_is_named(tmp_path: Path) -> None:
    from pixart_cli.models.sets import Sets

    path = tmp_path / "blinks.json"
    path.write_text('{"schema_version": "pixart.blinks/1", "session": "s", "blinks": []}')
    with pytest.raises(InvalidInput, match=r"blinks\.json: expected a pixart\.sets/1 file, got pixart\.blinks/1"):
        io.read_model(path, Sets)
    path.write_text("[1, 2]")
    with pytest.raises(InvalidInput, match="got a JSON array"):
        io.read_model(path, Sets)


@pytest.mark.parametrize("content,expected", [
    (b'{\n  "schema_version": "pixart.sets/1"\n}\n', "looks like a whole-document JSON file"),
    (b"(1765000000.000001) slcan0 068#0331027701B20273\n", "looks like a CAN log: run `pixart capture"),
    (b'{"schema_version": "pixart.rig/1"}\n', r"expected a capture \(pixart.capture/1 JSON Lines"),
])
def test_wrong_file_for_a_capture_reader_is_named(tmp_path: Path, content: bytes, expected: str) -> None:
    from pixart_cli.formats.capture import read_capture

    path = tmp_path / "in.json"
    path.write_bytes(content)
    with pytest.raises(InvalidInput, match=expected):
        read_capture(path)


def test_open_binary_names_a_directory_and_reads_gzip(tmp_path: Path) -> None:
    with pytest.raises(InvalidInput, match="is a directory, expected a file"):
        with io.open_binary(tmp_path):
            pass
    path = tmp_path / "x.gz"
    path.write_bytes(gzip.compress(b"hello\n"))
    with io.open_binary(path) as fh:
        assert fh.read() == b"hello\n"
