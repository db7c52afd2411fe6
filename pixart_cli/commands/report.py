"""``pixart report result.json [--sets sets.json] [--localize points.json] -o report.html``."""

from __future__ import annotations

import click

from pixart_cli.commands.common import finite_float, input_path, output_option, summary


@click.command("report")
@click.argument("result_path", metavar="RESULT", type=input_path())
@click.option("--sets", "sets_path", type=input_path(allow_dash=False),
              help="Board observations (sets.json): image coverage when the result has no residuals.")
@click.option("--localize", "points_path", type=input_path(allow_dash=False),
              help="Localised points (points.json from pixart localize): cross-camera agreement.")
@click.option("--board-height", "board_height_m", type=finite_float(-10.0, 10.0), default=None,
              help="Board plane height for the footprints, m, -10..10 (default: the job's, else "
              "0.45).")
@output_option("Report file (HTML, '-' for stdout).")
def command(result_path: str, sets_path: str | None, points_path: str | None,
            board_height_m: float | None, output: str) -> None:
    """Write a self-contained HTML report of RESULT (result.json): verdict, cameras, warnings,
    residuals, image coverage, footprints and overlap, board poses, cross-camera agreement.

    Plots are embedded as data URIs; the page loads no external resource.
    """
    from pixart_cli import io
    from pixart_cli.models.points import Points
    from pixart_cli.models.result import Result
    from pixart_cli.models.sets import Sets
    from pixart_cli.report import stage as report

    io.check_writable(output)
    result = report.attach_residuals(io.read_model(result_path, Result), result_path)
    sets = io.read_model(sets_path, Sets) if sets_path else None
    points = io.read_model(points_path, Points) if points_path else None
    text = report.render(result, sets, points, board_height_m=board_height_m)
    io.write_text_atomic(output, text)
    summary(f"report: {result.verdict.status}, {len(result.cameras)} cameras, "
            f"{len(text) // 1024} KiB -> {io.output_name(output)}")
