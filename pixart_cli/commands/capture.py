"""``pixart capture``: record a live CAN bus or replay a CAN log into a capture file (JSON Lines)."""

from __future__ import annotations

from typing import Any

import click

from pixart_cli.commands.common import (
    argv,
    check_interface,
    input_path,
    live_bus_options,
    load_rig,
    output_option,
    rig_option,
    stop_on_signals,
    summary,
)


@click.command("capture")
@rig_option(required=False)
@output_option("Capture file to write (JSON Lines; '-' for stdout).")
@click.option("--from-log", "log_path", type=input_path(),
              help="Replay a CAN log: candump -L (.log, fast path) or any python-can format "
                   "(.asc .blf .csv .trc .db ...), .gz included.")
@click.option("--format", "fmt", metavar="NAME",
              help="Log format instead of detection by suffix: candump, canutils (python-can's "
                   "candump reader), asc, blf, csv, db, mf4, trc.")
@live_bus_options
@click.option("--frames", "max_frames", type=click.IntRange(min=1), metavar="N",
              help="Live: stop after N frames stored.")
@click.option("--strict", is_flag=True, help="Any malformed, remote, FD or error frame or DROPCOUNT "
                                               "line is fatal (exit 3, naming the line).")
@click.option("--reconnect", is_flag=True, help="Live: reopen a lost bus with backoff instead of exit 1.")
def command(rig_path: str | None, output: str, log_path: str | None, fmt: str | None,
            interface: str | None, channel: str | None, bitrate: int | None, duration: float | None,
            max_frames: int | None, strict: bool, reconnect: bool, slcan_reader: str) -> None:
    """Record CAN frames into a capture file: live from a bus, or replayed from a log.

    Live runs until --duration, --frames, Ctrl-C or SIGTERM (a clean stop: exit 0, nothing lost);
    chunks are flushed every second, so a killed capture loses at most the last second. A replay
    stopped by Ctrl-C or SIGTERM keeps what it read (trailer stop_reason signal) and exits 130 / 143.
    Valid frames are kept; everything else is counted in the trailer.
    """
    from pixart_cli import io
    from pixart_cli.errors import UsageError

    if (log_path is None) == (interface is None):
        raise UsageError("give exactly one source: --from-log FILE or --interface NAME")
    rig = load_rig(rig_path)
    io.check_writable(output)
    if log_path is not None:
        if duration is not None or max_frames is not None or reconnect:
            raise UsageError("--duration, --frames and --reconnect apply to live capture, not --from-log")
        trailer = _replay(log_path, rig, output, strict, fmt)
        source = io.display_name(log_path)
    else:
        assert interface is not None
        trailer = _live(interface, channel, rig, output, bitrate, duration, max_frames, strict,
                        reconnect, slcan_reader)
        source = f"{interface} {channel or ''}".strip()
    summary(_summary_line(io.output_name(output), source, trailer))
    _check_ids(trailer, rig)


def _check_ids(trailer: Any, rig: Any) -> None:
    """Exit 3 when frames arrived but none (or only some, while foreign camera ids speak) maps to a
    rig camera, or most points are off the rig's image (the file is kept for inspection)."""
    from pixart_cli.capture.ids import image_mismatch
    from pixart_cli.capture.stage import id_mismatch
    from pixart_cli.errors import InvalidInput

    msg = id_mismatch(trailer, rig) or image_mismatch(trailer, rig)
    if msg:
        raise InvalidInput(msg)


def _replay(log_path: str, rig: Any, output: str, strict: bool, fmt: str | None) -> Any:
    """The replay, SIGINT and SIGTERM asking it to stop after the block it is reading (it then
    writes what it has with a trailer and exits 130 / 143); a second signal stops at once, also
    with 128 + its number (SIGTERM: 143)."""
    import signal

    from pixart_cli import io
    from pixart_cli.capture import stage as capture
    from pixart_cli.errors import Interrupted

    stop = capture.StopRequest()
    again: list[int] = []

    def handler(signum: int, frame: Any) -> None:
        if stop.is_set():
            again.append(int(signum))
            raise KeyboardInterrupt
        stop.request(signum)
        if stop.blocked_reading(frame):   # waiting for a quiet pipe: stop now, not at the next data
            raise capture.StopNow

    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    progress = _Progress()
    try:
        return capture.replay(log_path, rig, output, strict=strict, fmt=fmt, argv=argv(),
                              on_progress=progress, stop=stop)
    except KeyboardInterrupt:
        if not again or again[-1] == signal.SIGINT:
            raise           # the CLI's 'interrupted', exit 130
        sig = signal.Signals(again[-1])
        raise Interrupted(f"terminated ({sig.name}, a second signal) while the replay into "
                          f"{io.output_name(output)} was stopping", int(sig)) from None
    finally:
        for sig, previous in old.items():
            signal.signal(sig, previous)
        progress.end()


def _live(interface: str, channel: str | None, rig: Any, output: str, bitrate: int | None,
          duration: float | None, max_frames: int | None, strict: bool, reconnect: bool,
          slcan_reader: str) -> Any:

    from pixart_cli.capture import stage as capture

    check_interface(interface)
    progress = _Progress()
    try:
        with stop_on_signals() as stop:
            return capture.live(interface, channel, rig, output, bitrate=bitrate, duration_s=duration,
                                max_frames=max_frames, strict=strict, reconnect=reconnect,
                                slcan_reader=slcan_reader, stop=stop, on_progress=progress, argv=argv())
    finally:
        progress.end()


class _Progress:
    """The capture's progress line (pixart_cli.progress): frames, rate, per-camera counts; a log
    replayed from a regular file (candump) gets a bar over its bytes, with its percentage and
    time left. The line starts with the first report (when the log's size is known)."""

    def __init__(self) -> None:
        from pixart_cli import progress

        self.progress = progress
        self.task: Any = None

    def __call__(self, info: Any) -> None:
        if self.task is None:
            size = info.size_bytes
            self.task = (self.progress.task("capture", total=int(size), show_pos=False) if size
                         else self.progress.task("capture", unit="frames"))
        cams = " ".join(f"{c}:{n}" for c, n in sorted(info.per_camera.items())[:20])
        rate = f"{info.rate_fps:,.0f}/s  [{cams}]"
        if info.size_bytes:
            self.task.update(min(info.read_bytes, info.size_bytes), status=f"{info.frames} frames, {rate}")
        else:
            self.task.update(info.frames, status=rate)

    def end(self) -> None:
        if self.task is not None:
            self.task.close()


def _summary_line(output: str, source: str, t: Any) -> str:
    """The one summary line: what was stored and what was counted."""
    cams = sum(1 for c in t.cameras if c.seen)
    missing = [c.name or str(c.camera_id) for c in t.cameras if not c.seen]
    extra = [str(c.camera_id) for c in t.cameras if not c.in_rig]
    parts = [f"capture: {output}: {t.frames} frames from {source} ({t.points} points, {t.absent_points} absent, "
             f"{cams} cameras)", f"stop: {t.stop_reason}"]
    counted = {"malformed": t.malformed, "unknown ids": sum(t.unknown_ids.values()),
               "error": t.error_frames, "remote": t.remote_frames, "FD": t.fd_frames,
               "dropped": t.dropcount}
    bad = ", ".join(f"{k} {v}" for k, v in counted.items() if v)
    if bad:
        parts.append(f"counted: {bad}")
    if missing:
        parts.append(f"never seen: {', '.join(missing)}")
    if extra:
        parts.append(f"not in rig: {', '.join(extra)}")
    off = [f"{c.name or c.camera_id} {c.out_of_image}" for c in t.cameras if c.out_of_image]
    if off:
        parts.append(f"points off the image (rejected): {', '.join(off)}")
    stuck = [f"{c.name or c.camera_id} {c.stuck_axis}" for c in t.cameras if c.stuck_axis]
    if stuck:
        parts.append(f"stuck axis: {', '.join(stuck)}")
    return "; ".join(parts)
