"""``pixart filter raw.json --rig RIG -o blinks.json``: average the point stream into LED blinks."""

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

_POSITIVE = finite_float(min=0, min_open=True)


@click.command("filter")
@click.argument("capture", type=input_path())
@rig_option()
@output_option("Blinks file to write ('-' for stdout).")
@click.option("--session", default=None, help="Session name (default: the capture file's stem).")
@click.option("--gate-px", type=_POSITIVE, default=None,
              help="Largest move of a blob between linked samples, px [6].")
@click.option("--max-gap", "max_gap_samples", type=click.IntRange(1, 20), default=None,
              help="Link samples up to this many apart (bridges lost samples, jumps and a dim "
              "LED's dropouts) [5].")
@click.option("--min-samples", type=click.IntRange(min=2), default=None,
              help="Fewest samples in a blink [max(3, half of on_s * rate)].")
@click.option("--max-samples", type=click.IntRange(min=2), default=None,
              help="Most samples in a blink; longer blobs are static [1.5 * on_s * rate + 2].")
@click.option("--outlier-sigma", type=_POSITIVE, default=None,
              help="Drop samples farther than this many robust sigmas from the median [4].")
@click.option("--drift-f", type=_POSITIVE, default=None,
              help="F statistic of the position trend above which a blink drifts [15].")
@click.option("--drift-min-px", type=finite_float(min=0), default=None,
              help="Drift over the blink always accepted below this, px [0.3].")
@click.option("--stuck-px", type=finite_float(min=0), default=None,
              help="A coordinate constant within each blink and changing less than this across "
              "4 consecutive blinks is stuck, px [0.5].")
@click.option("--mount", type=click.Choice(["floor", "free"]), default=None,
              help="How the board was carried: floor (flat on the robot at the board height, "
              "3-DoF poses) or free (hand-held, 6-DoF) [the capture header's, else free].")
@click.option("--board-height-m", type=_POSITIVE, default=None,
              help="Board plane height of a floor session, m [the capture header's, else the "
              "rig's board.height_m].")
@click.option("--param", "extra", multiple=True, metavar="NAME=VALUE",
              help="Any other filter parameter (see docs/filter_merge.md), e.g. quantum_px=1.")
def command(capture: str, rig_path: str, output: str, session: str | None, extra: tuple[str, ...],
            mount: str | None, board_height_m: float | None,
            **thresholds: float | int | None) -> None:
    """Follow blobs per camera by position, cut the stream into LED blinks and average each.

    Rejected tracks are counted by reason: jump (single samples), short, long (static blobs,
    sunlight), drift (board moving), stuck_axis (a camera with a constant coordinate).
    Exit 3 for an unreadable capture or one without frames of the rig's cameras, 1 when no blink
    was found.
    """
    from pixart_cli import io
    from pixart_cli.commands.common import load_rig
    from pixart_cli.errors import RuntimeFailure
    from pixart_cli.filter import stage

    rig = load_rig(rig_path)
    io.check_writable(output)
    params = stage.params_from_options({k: v for k, v in thresholds.items() if v is not None}, extra)
    blinks = stage.run(capture, rig, params, session=session, mount=mount,
                       board_height_m=board_height_m)
    rejected = ", ".join(f"{k} {v}" for k, v in blinks.rejected.items()) or "none"
    if not blinks.blinks:
        raise RuntimeFailure(f"{io.display_name(capture)}: no blinks found in {blinks.frames} "
                             f"frames (rejected: {rejected})")
    io.write_model(output, blinks)
    if verbosity() >= 1:
        for cam in blinks.cameras:
            rej = " ".join(f"{k}={v}" for k, v in cam.rejected.items())
            stuck = f" STUCK {cam.stuck_axis}" if cam.stuck_axis else ""
            click.echo(f"  camera {cam.camera_id:3d}: {cam.frames:8d} frames {cam.blinks:6d} "
                       f"blinks {rej}{stuck}", err=True)
    mount_note = (f", floor session at {blinks.board_height_m:g} m" if blinks.mount == "floor"
                  else "")
    summary(f"filter: {len(blinks.blinks)} blinks from {blinks.frames} frames of "
            f"{sum(1 for c in blinks.cameras if c.frames)} cameras -> {io.output_name(output)}; "
            f"rejected: {rejected}{mount_note}")
