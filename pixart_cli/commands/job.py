"""``pixart job --rig RIG sets.json -o job.json [--init-from result.json]``."""

from __future__ import annotations

import click

from pixart_cli.commands.common import input_path, load_rig, output_option, rig_option, summary


@click.command("job")
@rig_option()
@click.argument("sets_path", metavar="SETS", type=input_path())
@output_option("Job file to write (its data file is written beside it).")
@click.option("--init-from", "init_from", type=input_path(allow_dash=False),
              help="An earlier result.json whose intrinsics and camera poses start the solve.")
@click.option("--floor", is_flag=True,
              help="Board poses flat on the floor at the rig's board.height_m (3 DoF each).")
@click.option("--mark", "marks", multiple=True, metavar="PRESS:X,Y[,SIGMA]",
              help="A press on a marked floor point (repeat; two or more fix the frame's x, y and yaw): "
              "PRESS its index in sets.json or t=UNIX_S, X, Y the mark in m, SIGMA the placement m "
              "(default 0.002). Replaces the rig's floor_marks.")
def command(rig_path: str, sets_path: str, output: str, init_from: str | None, floor: bool,
            marks: tuple[str, ...]) -> None:
    """Write a visgeom-style calibration job from a rig and its board observations (sets.json).

    The job has one board-pose sequence, one global transform per camera (the rig's pose guess as
    initial value and soft prior) and one ir_data block per camera; the data file (a JSON array,
    one entry per press) is written beside the job as <job stem>_data.json.
    """
    from pathlib import Path

    from pixart_cli import io
    from pixart_cli.errors import UsageError
    from pixart_cli.job.stage import build
    from pixart_cli.models.result import Result
    from pixart_cli.models.sets import Sets

    if io.is_stream_output(output):
        raise UsageError("-o: the job needs a file path (its data file is written beside it)")
    rig = load_rig(rig_path)
    rig.check_plausible(io.display_name(rig_path))   # pose guesses in degrees / mm / copied: exit 3
    sets = io.read_model(sets_path, Sets)
    prev = io.read_model(init_from, Result) if init_from else None
    out = Path(output)
    io.check_writable(out)
    from pixart_cli.job.marks import parse_cli

    job, files = build(rig, sets, prev, data_name=f"{out.stem}_data.json", floor=floor,
                       marks=parse_cli(marks) if marks else None)
    # the set switches together: every data file complete before any rename, job.json last
    io.write_files_atomic([*((out.parent / n, io.dump_json(c)) for n, c in files.items()),
                           (out, io.dump_json(job))])
    n_obs = sum(len(f) for content in files.values() for f in content)
    summary(f"job: {out}: {len(job['cameras'])} cameras, {n_obs} observations in "
            f"{max((len(c) for c in files.values()), default=0)} presses")
