"""``pixart simulate``: write a simulated CAN capture, its ground truth and the nominal rig."""

from __future__ import annotations

from typing import Any

import click

from pixart_cli.commands.common import finite_float, input_path, load_rig, rig_option, summary
from pixart_cli.simulate.options import FORMATS, PRESET_NAMES


@click.command("simulate")
@rig_option(required=False)
@click.option("--preset", type=click.Choice(PRESET_NAMES),
              help="Bundled rig instead of --rig: ceiling4 (the lab) or ceiling16 (4x4 grid).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True,
              help="Output folder (capture.<ext>, truth.json, rig.json).")
@click.option("--presses", type=click.IntRange(min=0), default=80, show_default=True,
              help="Board presses (poses), at least 1 (ignored with --duration-s, unless --robots: "
                   "then a count, 0 for no board).")
@click.option("--robots", type=click.IntRange(min=0), default=0, show_default=True,
              help="Robots driving under the cameras for --duration-s, blinking their LED codes "
                   "(the rig's robots, else tb1..tbN); their paths go to truth.json.")
@click.option("--duration-s", type=finite_float(min=0, min_open=True),
              help="Capture length instead of --presses: as many presses as fit (benchmarks).")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed.")
@click.option("--rate-hz", type=finite_float(1.0, 10_000.0),
              help="Camera sample rate, 1..10000 Hz [default: the rig's sample_rate_hz].")
@click.option("--noise-px", type=finite_float(min=0.0), default=0.4, show_default=True,
              help="Gaussian pixel noise per coordinate, >= 0.")
@click.option("--glitch-rate", type=finite_float(0.0, 1.0), default=0.005, show_default=True,
              help="Per-sample probability of a single-sample jump to a random place, 0..1.")
@click.option("--lost-rate", type=finite_float(0.0, 1.0), default=0.001, show_default=True,
              help="Per-frame probability that a frame is never sent, 0..1.")
@click.option("--sun", is_flag=True, help="A static false blob in slot 0 of one camera.")
@click.option("--sun-camera", type=int, help="Camera id of the sun blob (implies --sun).")
@click.option("--silent-camera", type=int, help="Camera id that goes silent for --silent-s.")
@click.option("--silent-s", type=finite_float(min=0.0), default=20.0, show_default=True,
              help="Silent time, s (>= 0).")
@click.option("--stuck-camera", type=int, help="Camera id with one axis stuck at a constant.")
@click.option("--stuck-axis", type=click.Choice(["x", "y"]), default="x", show_default=True)
@click.option("--moving-fraction", type=finite_float(0.0, 1.0), default=0.1, show_default=True,
              help="Fraction of presses whose board is still moving at the start, 0..1.")
@click.option("--tilted-fraction", type=finite_float(0.0, 1.0), default=0.4, show_default=True,
              help="Fraction of presses tilted by hand (the rest ride flat on the robot), 0..1.")
@click.option("--max-tilt-deg", type=finite_float(0.0, 80.0), default=40.0, show_default=True,
              help="Largest hand tilt of the board, 0..80 deg.")
@click.option("--cutoff-deg", type=finite_float(0.0, 90.0, min_open=True), default=30.0,
              show_default=True,
              help="A camera further off the LED axis than this (deg, below 90) does not see the LED.")
@click.option("--plan", "plan_path", type=input_path(allow_dash=False),
              help="Follow a plan.json (pixart plan): its presses' board poses, in order.")
@click.option("--plan-mount", type=click.Choice(["floor", "free"]), default=None,
              help="Only the plan's presses of this mount (one session per mount).")
@click.option("--plan-height-m", type=finite_float(0.0, 5.0, min_open=True), default=None,
              help="Only the plan's presses at this board height, m.")
@click.option("--exact", is_flag=True, help="Use the rig as the truth (no perturbation).")
@click.option("--format", "fmt", type=click.Choice(FORMATS), default="log",
              show_default=True, help="Capture format (asc, blf via python-can's writers).")
@click.option("--gzip", "gz", is_flag=True, help="Write capture.log.gz.")
@click.option("--capture-name", help="Capture file name in OUT (a name ending .gz is gzip-compressed).")
@click.option("--start-time", type=finite_float(min=0.0),
              help="Unix time of the capture start, s (default ~1765000000).")
def command(rig_path: str | None, preset: str | None, out_dir: str, presses: int, robots: int,
            duration_s: float | None, seed: int, rate_hz: float | None, noise_px: float, glitch_rate: float,
            lost_rate: float, sun: bool, sun_camera: int | None, silent_camera: int | None,
            silent_s: float, stuck_camera: int | None, stuck_axis: str, moving_fraction: float,
            tilted_fraction: float, max_tilt_deg: float, cutoff_deg: float, exact: bool, fmt: str, gz: bool,
            capture_name: str | None, start_time: float | None, plan_path: str | None = None,
            plan_mount: str | None = None, plan_height_m: float | None = None) -> None:
    """Simulate the rig's CAN stream with ground truth (docs/simulate.md).

    Writes OUT/capture.log (candump -L), truth.json (true cameras, board poses, sightings, faults)
    and rig.json (the nominal rig a user would write, not the truth).
    """
    from pathlib import Path

    from pixart_cli.errors import InvalidInput, UsageError
    from pixart_cli.simulate import stage as simulate

    if (rig_path is None) == (preset is None):
        raise UsageError("give exactly one of --rig RIG or --preset NAME")
    if presses == 0 and not robots:
        raise click.BadParameter("0 presses is a driving run: give --robots N and --duration-s",
                                 param_hint="'--presses'")
    rig = load_rig(rig_path) if rig_path is not None else simulate.preset(str(preset))
    kwargs: dict[str, Any] = dict(
        lost_rate=lost_rate, sun_camera=sun_camera, silent_camera=silent_camera,
        silent_duration_s=silent_s, stuck_camera=stuck_camera, stuck_axis=stuck_axis,
        moving_fraction=moving_fraction, tilted_fraction=tilted_fraction, cutoff_deg=cutoff_deg,
        max_tilt_deg=max_tilt_deg,
        exact=exact, gzip=gz, capture_name=capture_name, duration_s=duration_s,
        start_time_s=start_time, robots=robots)
    if plan_path is not None:
        kwargs["plan_poses"] = _plan_poses(rig, plan_path, plan_mount, plan_height_m)
        presses = len(kwargs["plan_poses"])
    from pixart_cli import progress as progress_line

    try:
        with progress_line.task("simulate", total=1, unit="blocks") as bar:
            progress = bar.callback()
            truth = simulate.run(rig, Path(out_dir), presses=presses, seed=seed,
                                 rate_hz=rate_hz if rate_hz is not None else rig.sample_rate_hz,
                                 noise_px=noise_px, glitch_rate=glitch_rate, sun=sun, fmt=fmt,
                                 progress=progress, **kwargs)
    except InvalidInput as exc:  # the stage names the rig "rig"; name the file instead
        text = str(exc)
        if rig_path is not None and text.startswith("rig: "):
            raise InvalidInput(f"{rig_path}: {text[5:]}") from None
        raise
    faults = ", ".join(f"{k} {v}" for k, v in (truth.fault_counts or {}).items() if v)
    driving = f"{len(truth.robots)} robots, " if truth.robots else ""
    summary(f"simulate: {truth.n_frames} frames, {len(truth.presses)} presses, {driving}{len(truth.cameras)} "
            f"cameras, {(truth.t_end_s or 0) - (truth.t_start_s or 0):.1f} s -> "
            f"{Path(out_dir) / str(truth.capture)} (faults: {faults or 'none'})")


def _plan_poses(rig: Any, path: str, mount: str | None, height_m: float | None
                ) -> tuple[tuple[tuple[float, ...], bool], ...]:
    """The board poses of a plan's presses (filtered by mount and height) for SimOptions.plan_poses."""
    import numpy as np

    from pixart_cli import io
    from pixart_cli.errors import UsageError
    from pixart_cli.models.plan import Plan
    from pixart_cli.plan.info import board_pose

    plan = io.read_model(path, Plan)
    centre = np.asarray(rig.board.points_m, dtype=float).mean(0)
    out = []
    for p in plan.presses:
        if (mount is not None and p.mount != mount) or (
                height_m is not None and abs(p.height_m - height_m) > 1e-6):
            continue
        T = board_pose(np.array([p.x_m, p.y_m, p.height_m]), p.yaw_rad, np.asarray(p.tilt_rad), centre)
        out.append((tuple(float(v) for v in T.ravel()), p.mount == "free"))
    if not out:
        raise UsageError(f"{io.display_name(path)}: no press of the plan matches --plan-mount / --plan-height-m")
    return tuple(out)
