"""``pixart localize SOURCE --calib result.json [--height-m 0.45] -o points.json``."""

from __future__ import annotations

import click

from pixart_cli.commands.common import argv, finite_float, input_path, output_option, summary


@click.command("localize")
@click.argument("source", type=input_path())
@click.option("--calib", "calib_path", type=input_path(allow_dash=False), required=True,
              help="Calibration (result.json).")
@click.option("--height-m", type=finite_float(-10.0, 10.0), default=0.45, show_default=True,
              help="Height of the plane single-camera LEDs are placed on, m (reference frame z, "
              "-10..10).")
@output_option("Points file to write (points.json, '-' for stdout).")
def command(source: str, calib_path: str, height_m: float, output: str) -> None:
    """Place every LED of a capture (raw.json) or blinks file in the reference frame.

    One camera: where its ray meets the plane z = --height-m. Two or more cameras at the same time:
    triangulated, and how far apart the cameras put it (mm) is reported per LED and summarised
    (median, p95, per camera pair): the calibration's own test.

    Cameras of SOURCE that the calibration lacks are dropped with a warning naming them. Exit 3
    for an unreadable input, 1 when no LED could be localised.
    """
    from pixart_cli import __version__, io
    from pixart_cli.errors import RuntimeFailure
    from pixart_cli.localize import stage as localize
    from pixart_cli.models.base import InputFile, Provenance
    from pixart_cli.models.result import Result

    io.check_writable(output)
    calib = io.read_model(calib_path, Result)
    points = localize.run(source, calib, height_m=height_m)
    if not points.points:
        s = points.summary
        why = ", ".join(f"{k} {v}" for k, v in s.get("dropped", {}).items()) or "no observations"
        unknown = s.get("unknown_camera_ids") or []
        hint = (f"; cameras {', '.join(map(str, unknown))} are not in {io.display_name(calib_path)}"
                if unknown else "")
        raise RuntimeFailure(f"{io.display_name(source)}: no LED could be localised (dropped: "
                             f"{why}){hint}")
    points.calib = InputFile.model_validate(io.input_file(calib_path))
    points.provenance = Provenance(tool_version=__version__, argv=argv(),
                                   inputs=[points.source, points.calib] if points.source else [])
    io.write_model(output, points)
    s = points.summary
    med = s["spread_mm"]["median"]
    p95 = s["spread_mm"]["p95"]
    summary(f"localize: {s['n_points']} LEDs ({s['n_triangulated']} triangulated, {s['n_plane']} on "
            f"the plane z = {height_m} m); camera disagreement median "
            f"{'-' if med is None else f'{med:.1f}'} mm, p95 {'-' if p95 is None else f'{p95:.1f}'} mm "
            f"-> {io.output_name(output)}")
