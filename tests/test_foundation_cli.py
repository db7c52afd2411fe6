"""The CLI group: version, help for every command, documented commands, error mapping."""

from __future__ import annotations

from pathlib import Path

import click
import pytest

from pixart_cli import __version__
from pixart_cli.cli import COMMANDS, LazyGroup, cli
from pixart_cli.errors import EXIT_GATE, EXIT_INVALID_INPUT, EXIT_RUNTIME, EXIT_USAGE
from tests.conftest import ROOT, run_cli


def test_version() -> None:
    assert __version__ in run_cli(["--version"]).output


def listed_commands() -> list[str]:
    ctx = click.Context(cli)
    assert isinstance(cli, LazyGroup)
    return cli.list_commands(ctx)


def test_every_registered_command_exists() -> None:
    ctx = click.Context(cli)
    for name in COMMANDS:
        command = cli.get_command(ctx, name)
        assert isinstance(command, click.Command) and command.name == name, name
    assert listed_commands() == list(COMMANDS)


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_command_has_help_and_is_in_readme(name: str) -> None:
    out = run_cli([name, "--help"]).output
    assert "Usage: " in out and name in out
    readme = (ROOT / "README.md").read_text()
    assert f"pixart {name}" in readme, f"README.md does not document `pixart {name}`"


def test_unknown_command_is_usage_error() -> None:
    result = run_cli(["no-such-stage"], expect=EXIT_USAGE)
    assert "No such command" in result.output


def test_schema_command_prints_and_rejects_unknown(tmp_path: Path) -> None:
    assert '"pixart.rig/1"' in run_cli(["schema", "rig.v1"]).output
    result = run_cli(["schema", "nope"], expect=EXIT_USAGE)
    assert "unknown schema 'nope'" in result.output
    run_cli(["schema", "--write", str(tmp_path / "s")])
    assert (tmp_path / "s" / "rig.v1.schema.json").exists()


def test_validate_rejects_unknown_kind(tmp_path: Path) -> None:
    path = tmp_path / "x.json"
    path.write_text('{"hello": 1}')
    result = run_cli(["validate", str(path)], expect=EXIT_INVALID_INPUT)
    assert "not a pixart file" in result.output


def test_exit_codes_are_the_documented_ones() -> None:
    assert (EXIT_RUNTIME, EXIT_USAGE, EXIT_INVALID_INPUT, EXIT_GATE) == (1, 2, 3, 4)
    readme = (ROOT / "README.md").read_text()
    for code in ("0", "1", "2", "3", "4"):
        assert f"| {code} |" in readme


def test_validate_checks_every_line_of_json_lines(tmp_path: Path) -> None:
    import orjson

    rig = orjson.loads((ROOT / "samples" / "rig.json").read_bytes())
    path = tmp_path / "lines.jsonl"
    bad = dict(rig, colour="red")
    path.write_bytes(orjson.dumps(rig) + b"\n" + orjson.dumps(rig) + b"\n")
    assert "valid JSON Lines, 2 lines of pixart.rig/1" in run_cli(["validate", str(path)]).output
    path.write_bytes(orjson.dumps(rig) + b"\n" + orjson.dumps(bad) + b"\n")
    result = run_cli(["validate", str(path)], expect=EXIT_INVALID_INPUT)
    assert "lines.jsonl: line 2: colour: unknown key" in result.output
