"""``pixart solve job.json -o result.json [--max-rms PX] ...``."""

from __future__ import annotations

from typing import Any

import click

from pixart_cli.commands.common import (
    argv,
    finite_float,
    input_path,
    output_option,
    summary,
    verbosity,
)
from pixart_cli.solver.losses import LOSSES

INLINE_RESIDUALS = 20000   # more rows than this go to <result stem>_residuals.json beside the result


@click.command("solve")
@click.argument("job_path", metavar="JOB", type=input_path())
@output_option("Result file to write (written even when rejected).")
@click.option("--max-rms", "max_rms", type=finite_float(min=0, min_open=True), help="Gate: reject when the overall RMS exceeds PX.")
@click.option("--min-observations", "min_obs", type=int, default=3, show_default=True,
              help="Gate: board observations each camera needs.")
@click.option("--cross-validate", is_flag=True, help="Also solve even and odd presses apart and compare.")
@click.option("--loss", type=click.Choice(LOSSES),
              help="Robust loss (default: the job's, else huber).")
@click.option("--outlier-sigma", "outlier_sigma", type=finite_float(min=0), default=5.0, show_default=True,
              help="Reject points whose studentized residual (residual / (sigma sqrt(1 - leverage))) "
              "exceeds K sigma; 0 = no rejection (a plain least-squares fit, as cv2.stereoCalibrate).")
@click.option("--max-outliers", "max_outlier_fraction", type=finite_float(min=0), default=0.05,
              show_default=True, help="Gate: reject when more than this fraction of the points (overall, "
              "or of one camera) are outliers.")
@click.option("--max-prior-sigma", "max_prior_sigma", type=finite_float(min=0, min_open=True), default=5.0,
              show_default=True, help="Gate: reject when a solved camera pose is further than this many "
              "sigmas from its pose guess.")
@click.option("--max-noise-ratio", "max_noise_ratio", type=finite_float(min=0, min_open=True), default=1.5,
              show_default=True, help="Gate: reject when the residuals exceed the measured point noise "
              "by more than this factor (ir_data jobs).")
@click.option("--max-crossval-ratio", "max_crossval_ratio", type=finite_float(min=0, min_open=True),
              default=3.0, show_default=True, help="Gate (with --cross-validate): reject when the halves "
              "disagree by more than this many times what their sigmas predict.")
def command(job_path: str, output: str, max_rms: float | None, min_obs: int, cross_validate: bool,
            loss: str | None, outlier_sigma: float, **gates: Any) -> None:
    """Solve a visgeom job (intrinsics, camera poses, board poses) and write result.json.

    Exit 4 when the solve fails or a gate rejects the result (the result is still written, marked
    rejected). The gates (docs/job_solve.md, "Gates"): convergence, observations per camera, outlier
    fraction, solved poses against the pose guesses, residuals against the measured noise, the
    reference frame, and with --cross-validate the halves' disagreement against its prediction. With -v, a visgeom-style summary of intrinsics and transforms goes to stderr.
    """
    from pathlib import Path

    from pixart_cli import io
    from pixart_cli.errors import GateFailed
    from pixart_cli.models.base import InputFile
    from pixart_cli.models.result import result_json, rows_json, summary_figures
    from pixart_cli.solve.stage import run

    io.check_writable(output)
    job = io.read_json(job_path)
    job_dir = Path(job_path).parent if job_path != "-" else Path.cwd()
    result = run(job, job_dir, max_rms_px=max_rms, cross_validate=cross_validate, argv=argv(),
                 inputs=[InputFile(path=job_path, sha256=io.sha256_file(job_path))],
                 name=io.display_name(job_path), loss=loss, min_observations=min_obs,
                 outlier_sigma=outlier_sigma, **gates)
    files: list[tuple[Path, bytes]] = []   # a residuals sidecar switches together with its result
    # a streamed output (-, a FIFO, /dev/stdout) has no folder to put a sidecar in: residuals stay inline
    if (result.residuals is not None and len(result.residuals) > INLINE_RESIDUALS
            and not io.is_stream_output(output)):
        side = Path(output).with_name(Path(output).stem + "_residuals.json")
        files.append((side, io.dump_json(rows_json(result.residuals))))
        result.residuals, result.residuals_file = None, side.name
    io.write_files_atomic([*files, (Path(output) if output != "-" else output,
                                    io.dump_json(result_json(result)))])
    if verbosity() >= 1:
        from pixart_cli.solve.visgeom_summary import render
        click.echo(render(result), err=True)
    rms = "n/a" if result.rms_px is None else f"{result.rms_px:.3f} px"
    v = result.verdict
    head = (f"REJECTED ({v.reason})" if v.status == "rejected"
            else ", ".join(x for x in ("accepted", summary_figures(result)) if x))
    summary(f"solve: {io.output_name(output)}: {head}, {len(result.cameras)} cameras, rms {rms} "
            f"(per-point), {result.n_points} points, "
            f"{sum(c.n_outliers for c in result.cameras)} outliers rejected"
            f"{f' (> {outlier_sigma:g} sigma)' if outlier_sigma > 0 else ' (rejection off)'}, "
            f"{len(result.warnings)} warnings, "
            f"{_iterations(result.convergence.iterations, result.convergence.iterations_all)}")
    if result.verdict.status == "rejected":
        raise GateFailed(f"result rejected ({result.verdict.reason}); written to {output}")


def _iterations(final: int, every: int | None) -> str:
    """The summary's iteration count: the final solve's, and that of every solve the stage made
    (result.convergence.iterations_all) when more."""
    return f"{final} iterations" + (f" ({every} in all solves)" if every and every > final else "")
