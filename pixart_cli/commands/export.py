"""``pixart export result.json --format FMT -o OUTDIR``: the calibration in its consumers' formats."""

from __future__ import annotations

import click

from pixart_cli.commands.common import input_path, summary
from pixart_cli.export import FORMATS


@click.command("export")
@click.argument("result_path", metavar="RESULT", type=input_path())
@click.option("-f", "--format", "formats", multiple=True, required=True,
              type=click.Choice([*FORMATS, "all"]),
              help="Export format (repeatable; 'all' = every format). "
                   + "; ".join(f"{k}: {v.description}" for k, v in FORMATS.items()) + ".")
@click.option("-o", "--output", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Output folder (one sub-folder per format when several are given).")
@click.option("--require-accepted", is_flag=True,
              help="Refuse (exit 4, nothing written) when the result's verdict is rejected.")
def command(result_path: str, formats: tuple[str, ...], out_dir: str, require_accepted: bool) -> None:
    """Write RESULT (result.json) for OpenCV, ROS, the pixart ROS package, visgeom or as JSON.

    One file per camera named after the camera, plus rig-wide files. Models a format cannot hold
    are fitted to its model over the image; the fit's RMS and worst error (px) go to
    <camera>.fit.json and the summary line. A rejected result is exported with a warning (every
    file states the verdict), or refused with --require-accepted.
    """
    import logging
    from pathlib import Path

    from pixart_cli import io
    from pixart_cli.errors import GateFailed
    from pixart_cli.export import stage as export
    from pixart_cli.models.result import Result

    result = io.read_model(result_path, Result)
    rejected = result.verdict.status != "accepted"
    why = result.verdict.reason or ", ".join(result.verdict.failed) or "no reason given"
    if rejected and require_accepted:
        raise GateFailed(f"{io.display_name(result_path)}: verdict is rejected ({why}); "
                         "nothing exported (--require-accepted)")
    if rejected:
        logging.getLogger("pixart_cli.commands.export").warning(
            "%s: exporting a REJECTED calibration (%s)", io.display_name(result_path), why)
    chosen = list(FORMATS) if "all" in formats else list(dict.fromkeys(formats))
    # one folder switched as a whole (several formats: one sub-folder each), never a mix
    paths, fits = export.run_formats(result, chosen, Path(out_dir), result_path=result_path)
    if fits:
        worst = max(fits, key=lambda f: f["max_px"])
        fit_text = (f"{len(fits)} lens-model fit(s), worst {worst['max_px']:.3g} px, rms "
                    f"{worst['rms_px']:.3g} px ({worst['camera']}: {worst['target_model']} to {worst['source_model']})")
    else:
        fit_text = "all intrinsics exact"
    flag = " (REJECTED result)" if rejected else ""
    summary(f"export{flag}: {', '.join(chosen)}: {len(paths)} files in {out_dir}; {fit_text}")
