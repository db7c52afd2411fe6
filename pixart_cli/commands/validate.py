"""``pixart validate FILE...``: check pipeline files against their schemas."""

from __future__ import annotations

import click

from pixart_cli.commands.common import input_path, summary


@click.command("validate")
@click.argument("files", nargs=-1, required=True, type=input_path())
def command(files: tuple[str, ...]) -> None:
    """Check each FILE (rig, capture, blinks, sets, job, result, ...) against its schema.

    The kind of file is recognised from its schema_version (or header line). Exit 3 on the first
    invalid file, with one line naming the file and JSON path.
    """
    from pixart_cli.schemas import detect_and_validate

    for path in files:
        summary(detect_and_validate(path))
