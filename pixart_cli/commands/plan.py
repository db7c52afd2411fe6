"""``pixart plan --rig RIG [--calib result.json] [--sets sets.json] [--heights-m 0.15,0.45,0.9]
[--target KIND] -n N -o plan.json``."""

from __future__ import annotations

import click

from pixart_cli.commands.common import (
    argv,
    input_path,
    output_option,
    rig_option,
    summary,
    verbosity,
)


def _heights(ctx: click.Context, param: click.Parameter, value: str | None) -> list[float] | None:
    if value is None:
        return None
    try:
        out = [float(v) for v in value.split(",") if v.strip()]
    except ValueError:
        raise click.BadParameter(f"{value!r}: expected heights in m separated by commas") from None
    if not out or any(not (0.0 < h < 3.0) for h in out):
        raise click.BadParameter(f"{value!r}: expected heights in (0, 3) m")
    return out


@click.command("plan")
@rig_option()
@click.option("--calib", "calib_path", type=input_path(allow_dash=False),
              help="Current calibration (result.json): plan from what it already knows [rig priors].")
@click.option("--sets", "sets_path", type=input_path(allow_dash=False),
              help="Presses already made (sets.json): without --calib their information is added to "
              "the rig's priors (a plan before any solve); with --calib they are only shown.")
@click.option("--target", "target_spec", default=None, metavar="KIND",
              help="What to minimise: localisation_p95_mm, focal_sigma:<camera>, worst_camera_height "
              "[localisation_p95_mm].")
@click.option("--heights-m", callback=_heights, default=None,
              help="LED heights the robots carry, m, comma-separated [the rig's board.height_m].")
@click.option("-n", "n", type=click.IntRange(1, 1000), default=20, show_default=True,
              help="Presses to plan.")
@click.option("--picture", type=click.Path(dir_okay=False), default=None,
              help="Floor picture (PNG) with the numbered presses and the predicted map [<plan stem>.png].")
@output_option("Plan file to write (plan.json).")
def command(rig_path: str, calib_path: str | None, sets_path: str | None, target_spec: str | None,
            heights_m: list[float] | None, n: int, picture: str | None, output: str) -> None:
    """Choose the next N presses that most reduce the p95 localisation sigma over the floor (or
    another --target).

    Candidates: the robot with the board flat at each of the rig's board.heights_m (x, y, yaw on a
    grid) and hand-held poses tilted about the board's x or y axis. Greedy on the information
    matrix (the expected covariance after each press). Writes plan.json, a floor picture and
    prints a table (-q: only the summary). Exit 3 for an invalid rig, calibration, sets or target.
    """
    from pathlib import Path

    from pixart_cli import __version__, io
    from pixart_cli.commands.common import load_rig
    from pixart_cli.models.base import Provenance
    from pixart_cli.models.result import Result
    from pixart_cli.models.sets import Sets
    from pixart_cli.plan import picture as pic
    from pixart_cli.plan import stage

    rig = load_rig(rig_path)
    io.check_writable(output)
    calib = io.read_model(calib_path, Result) if calib_path else None
    sets = io.read_model(sets_path, Sets) if sets_path else None
    plan, state = stage.run(rig, calib, heights_m=heights_m, n=n, sets=sets, target_spec=target_spec)
    plan.provenance = Provenance(tool_version=__version__, argv=argv(), inputs=[])
    files: list[tuple[str | Path, bytes]] = []   # the picture and the plan switch together
    if picture or not io.is_stream_output(output):   # a plan streamed to a pipe: no picture beside it
        pth = Path(picture) if picture else Path(output).with_suffix(".png")
        files.append((pth, pic.png(plan, state)))
    io.write_files_atomic([*files, (output, io.dump_json(plan))])
    if verbosity() >= 0:
        for line in stage.table_lines(plan):
            click.echo(line, err=True)
    nf = sum(p.mount == "floor" for p in plan.presses)
    t = plan.target
    other = "" if t.kind == "localisation_p95_mm" else (
        f"; {t.kind}{':' + t.camera if t.camera else ''}: {plan.predicted.target_before:.3g} -> "
        f"{plan.predicted.target_after:.3g} {t.units}")
    summary(f"plan: {len(plan.presses)} presses ({nf} floor, {len(plan.presses) - nf} hand-held) -> "
            f"{io.output_name(output)}; predicted p95 at {','.join(f'{h:g}' for h in t.heights_m)} m: "
            f"{plan.predicted.before_mm:.3g} -> {plan.predicted.after_mm:.3g} mm{other}")
