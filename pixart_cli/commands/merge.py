"""``pixart merge blinks.json [more.json ...] --rig RIG -o sets.json``: blinks -> board observations."""

from __future__ import annotations

import click

from pixart_cli.commands.common import (
    finite_float,
    input_path,
    output_option,
    rig_option,
    summary,
    verbosity,
)


@click.command("merge")
@click.argument("blinks", nargs=-1, required=True, type=input_path())
@rig_option()
@output_option("Sets file to write ('-' for stdout).")
@click.option("--tolerance-s", type=finite_float(min=0, min_open=True), default=None,
              help="Largest distance of a blink start from its schedule time, s [period / 4].")
def command(blinks: tuple[str, ...], rig_path: str, output: str, tolerance_s: float | None) -> None:
    """Group the blinks of every camera into presses by the blink schedule and write one board
    observation per press and camera (complete: every LED; partial: all but one).

    Several files (sessions) merge into one; each press keeps its session. The summary gives, per
    camera, complete/partial observations and, per camera pair, shared presses (-v prints them
    all). Exit 3 for an invalid blinks file, a file given twice (or two blinks files of one
    capture), two files with one session name, or a rig without any of the blinks' cameras; 1
    when no press was found.
    """
    from pixart_cli import io
    from pixart_cli.commands.common import load_rig
    from pixart_cli.errors import RuntimeFailure
    from pixart_cli.merge import stage
    from pixart_cli.models.base import InputFile
    from pixart_cli.models.blinks import Blinks

    rig = load_rig(rig_path)
    io.check_writable(output)
    stage.check_files(blinks, [None] * len(blinks))   # stdin twice, one file twice: before reading
    inputs = [io.read_model(path, Blinks) for path in blinks]
    sources = [InputFile(**io.input_file(path)) for path in blinks]  # digests taken while read (a pipe too)
    stage.check_files(blinks, [src.sha256 for src in sources])       # two copies of one file
    sets = stage.run(inputs, rig, tol_s=tolerance_s,
                     names=[io.display_name(path) for path in blinks])
    sets.sources = sources
    if not sets.presses:
        raise RuntimeFailure(f"no press found in {len(blinks)} blinks file(s) "
                             f"({len(sets.rejected)} rejected)")
    io.write_model(output, sets)
    s = sets.summary
    if verbosity() >= 1:
        for line in stage.table_lines(sets):
            click.echo(line, err=True)
    cams = s["cameras"]
    weakest = min(cams, key=lambda n: (cams[n]["complete"], cams[n]["partial"]))
    pairs = s["pairs"]
    linked = {k: v for k, v in pairs.items() if v}
    pair_note = f"; {len(linked)} of {len(pairs)} camera pairs share presses"
    if linked:
        low = min(linked, key=lambda k: linked[k])
        pair_note += f" (fewest: {low} {linked[low]})"
    rej = ", ".join(f"{k} {v}" for k, v in {**s["rejected_presses"],
                                           **s["rejected_observations"]}.items()) or "none"
    summary(f"merge: {s['presses']} presses, {s['complete']} complete + {s['partial']} partial "
            f"observations from {len(blinks)} file(s) -> {io.output_name(output)}; weakest camera "
            f"{weakest} {cams[weakest]['complete']}+{cams[weakest]['partial']}{pair_note}; "
            f"rejected: {rej}")
