"""``pixart track``: robot poses (JSON Lines) from a live bus or a CAN log, a rig and a calibration."""

from __future__ import annotations

from typing import Any

import click

from pixart_cli.commands.common import (
    check_interface,
    input_path,
    live_bus_options,
    load_rig,
    output_option,
    rig_option,
    stop_on_signals,
    summary,
)


@click.command("track")
@rig_option(required=True)
@click.option("--calib", "calib_path", type=input_path(), required=True,
              help="Calibration (result.json): poses come out in its reference frame.")
@output_option("Pose lines to write (JSON Lines, tracks.jsonl; '-' for stdout).")
@click.option("--from-log", "log_path", type=input_path(),
              help="Replay a CAN log (candump -L or any python-can format, .gz included).")
@click.option("--format", "fmt", metavar="NAME", help="Log format instead of detection by suffix.")
@live_bus_options
@click.option("--udp", "udp", metavar="HOST:PORT",
              help="Also send each pose line as one UDP datagram (for a ROS bridge or a plotter).")
def command(rig_path: str, calib_path: str, output: str, log_path: str | None, fmt: str | None,
            interface: str | None, channel: str | None, bitrate: int | None, duration: float | None,
            slcan_reader: str, udp: str | None) -> None:
    """Localise the rig's robots (docs/track.md): one JSON line per robot and camera sample,
    {t_s, robot, x_m, y_m, theta_rad, sigma_xy_mm, sigma_theta_rad, cameras, leds}.

    Live runs until --duration, Ctrl-C or SIGTERM (exit 0); each read is tracked and its lines
    flushed at once.
    """
    from pixart_cli import io
    from pixart_cli.errors import UsageError
    from pixart_cli.models.result import Result
    from pixart_cli.track import stage

    if (log_path is None) == (interface is None):
        raise UsageError("give exactly one source: --from-log FILE or --interface NAME")
    if log_path is not None and duration is not None:
        raise UsageError("--duration applies to a live bus, not --from-log")
    rig = load_rig(rig_path)
    calib = io.read_model(calib_path, Result)
    stage.check_inputs(rig, calib, io.display_name(rig_path), io.display_name(calib_path))
    io.check_writable(output)
    send = _udp_sender(udp) if udp else None
    if log_path is not None:
        run = stage.replay(log_path, rig, calib, output, fmt=fmt, on_poses=send)
        source = io.display_name(log_path)
    else:
        assert interface is not None
        run = _live(interface, channel, rig, calib, output, bitrate, duration, slcan_reader, send)
        source = f"{interface} {channel or ''}".strip()
    robots = ", ".join(f"{k} {v}" for k, v in sorted(run.per_robot.items())) or "none"
    timing = f"{run.wall_s:.1f} s, CPU {run.cpu_s:.1f} s"
    if run.latency_s:
        import numpy as np

        p50, p99 = np.percentile(np.asarray(run.latency_s) * 1000, [50, 99])
        timing += f", latency p50 {p50:.2f} ms, p99 {p99:.2f} ms (frame arrival to line written)"
        c50, c99 = np.percentile(np.asarray(run.batch_cpu_s) * 1000, [50, 99])
        timing += f"; tracking CPU per read p50 {c50:.2f} ms, p99 {c99:.2f} ms"
    summary(f"track: {io.output_name(output)}: {run.poses} poses from {source} ({run.frames} frames; "
            f"{robots}); {run.tracker.get('tracks_started', 0)} tracks started, "
            f"{run.tracker.get('static_blobs', 0)} static blobs ignored; {timing}")


def _udp_sender(target: str) -> Any:
    """A callback sending each pose as one JSON datagram to HOST:PORT (UsageError for a bad target)."""
    import socket

    import orjson

    from pixart_cli.errors import UsageError

    host, _, port = target.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UsageError(f"--udp {target!r}: expected HOST:PORT, e.g. 127.0.0.1:9870")
    try:
        addr = socket.getaddrinfo(host, int(port), type=socket.SOCK_DGRAM)[0]
    except OSError as exc:
        raise UsageError(f"--udp {target!r}: {exc}") from None
    sock = socket.socket(addr[0], socket.SOCK_DGRAM)

    def send(poses: list[Any]) -> None:
        for p in poses:
            try:
                sock.sendto(orjson.dumps(p.as_dict()), addr[4])
            except OSError:  # nobody listening: the lines still go to the output
                pass

    return send


def _live(interface: str, channel: str | None, rig: Any, calib: Any, output: str, bitrate: int | None,
          duration: float | None, slcan_reader: str, send: Any = None) -> Any:

    from pixart_cli.track import stage

    check_interface(interface)
    with stop_on_signals() as stop:
        return stage.live(interface, channel, rig, calib, output, bitrate=bitrate, duration_s=duration,
                          slcan_reader=slcan_reader, stop=stop, on_poses=send)
