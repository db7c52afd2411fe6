"""``pixart schema``: print or write the JSON Schemas of every file format."""

from __future__ import annotations

import click

from pixart_cli.commands.common import summary


@click.command("schema")
@click.argument("name", required=False)
@click.option("--write", "write_dir", type=click.Path(file_okay=False),
              help="Write every schema into this folder (what `make schemas` does).")
@click.option("--list", "list_only", is_flag=True, help="List the schema names.")
def command(name: str | None, write_dir: str | None, list_only: bool) -> None:
    """Print the JSON Schema NAME (e.g. rig.v1), list them, or --write them all."""
    import sys

    from pixart_cli.errors import UsageError
    from pixart_cli.models import artifacts
    from pixart_cli.schemas import render_all, write_all

    if write_dir:
        names = write_all(write_dir)
        summary(f"schema: wrote {len(names)} schemas to {write_dir}")
        return
    if list_only or name is None:
        click.echo("\n".join(artifacts()))
        return
    files = render_all()
    key = f"{name}.schema.json"
    if key not in files:
        raise UsageError(f"unknown schema {name!r}, choose one of {', '.join(artifacts())}")
    sys.stdout.buffer.write(files[key])
