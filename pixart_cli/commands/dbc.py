"""``pixart dbc --rig RIG -o FILE``: a DBC of the rig's camera frames for cantools and CAN tools."""

from __future__ import annotations

import click

from pixart_cli.commands.common import load_rig, output_option, rig_option, summary


@click.command("dbc")
@rig_option(required=False)
@output_option("DBC file to write ('-' for stdout).")
def command(rig_path: str | None, output: str) -> None:
    """Write a DBC describing each camera frame of the rig (default: 16 cameras at base 0x64).

    Then `candump slcan0 | cantools decode pixart.dbc` shows points by camera; y == 1023 reads
    "absent".
    """
    from pixart_cli import io
    from pixart_cli.formats import dbc

    rig = load_rig(rig_path)
    io.check_writable(output)
    text = dbc.render(rig)
    io.write_text_atomic(output, text)
    summary(f"dbc: {io.output_name(output)}: DBC with {sum(line.startswith('BO_ ') for line in text.splitlines())} messages")
