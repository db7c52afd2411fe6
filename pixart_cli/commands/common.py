"""Option bundles and helpers shared by the stage commands (click only at import time)."""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import click

F = TypeVar("F", bound=Callable[..., Any])


class InputPath(click.Path):
    """An input file's path (``-`` = stdin when ``allow_dash``). A directory or an unreadable file
    is invalid input (exit 3, one line naming it), not click's usage block (exit 2); a missing one
    is left to the reader, which names it the same way."""

    def __init__(self, allow_dash: bool = True) -> None:
        super().__init__(dir_okay=True, allow_dash=allow_dash)

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        import os

        from pixart_cli.errors import InvalidInput

        text = os.fsdecode(value) if isinstance(value, bytes | os.PathLike) else str(value)
        if not (self.allow_dash and text == "-"):
            if os.path.isdir(text):
                raise InvalidInput(f"{text}: is a directory, expected a file")
            if os.path.exists(text) and not os.access(text, os.R_OK):
                raise InvalidInput(f"{text}: cannot read: permission denied")
        return super().convert(value, param, ctx)


def input_path(allow_dash: bool = True) -> InputPath:
    """The click type of an input file argument or option (:class:`InputPath`)."""
    return InputPath(allow_dash=allow_dash)


def rig_option(required: bool = True) -> Callable[[F], F]:
    """``--rig RIG``: the rig description file."""
    return click.option("--rig", "rig_path", type=input_path(),
                        required=required, help="Rig description (rig.json).")


def output_option(help_text: str = "Output file ('-' for stdout).") -> Callable[[F], F]:
    """``-o/--output FILE``; an output that is one of the command's input paths is refused (exit 3)."""
    def deco(f: F) -> F:
        import functools

        @functools.wraps(f)
        def checked(*args: Any, **kwargs: Any) -> Any:
            from pixart_cli import io

            ctx = click.get_current_context(silent=True)
            label = {p.name: p.opts[-1] if p.opts[-1].startswith("-") else p.human_readable_name
                     for p in (ctx.command.params if ctx else [])}
            io.refuse_output_is_input(kwargs["output"], {label.get(k, k): v for k, v in kwargs.items()
                                                         if k != "output"})
            return f(*args, **kwargs)

        return click.option("-o", "--output", "output", type=click.Path(allow_dash=True), required=True,
                            help=help_text)(checked)  # type: ignore[return-value]
    return deco


def setup_logging(verbosity: int) -> None:
    """-q -> errors only, default warnings, -v info, -vv debug; one line per record on stderr."""
    import logging

    level = {-1: logging.ERROR, 0: logging.WARNING, 1: logging.INFO}.get(verbosity, logging.DEBUG)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("pixart: %(levelname)s: %(message)s"))
    root = logging.getLogger("pixart_cli")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False


def _add_verbose(ctx: click.Context, param: click.Parameter, value: int) -> None:
    if value:
        obj = ctx.find_root().ensure_object(dict)
        if obj.get("verbosity", 0) >= 0:       # -q anywhere wins: cron asked for errors only
            obj["verbosity"] = obj.get("verbosity", 0) + value
        setup_logging(obj["verbosity"])


def _set_quiet(ctx: click.Context, param: click.Parameter, value: bool) -> None:
    if value:
        obj = ctx.find_root().ensure_object(dict)
        obj["verbosity"] = -1
        setup_logging(-1)


def global_options(f: F) -> F:
    """``-v/--verbose`` (count) and ``-q/--quiet``, accepted by the group and by every subcommand, so
    ``pixart -v solve J -o r.json`` and ``pixart solve J -o r.json -v`` mean the same. The level lives
    in the root context's ``obj["verbosity"]`` (read it with :func:`verbosity`); counts given at both
    places add up, and ``-q`` anywhere means quiet."""
    f = click.option("-q", "--quiet", is_flag=True, expose_value=False, callback=_set_quiet,
                     help="Only errors (for cron).")(f)
    f = click.option("-v", "--verbose", count=True, expose_value=False, callback=_add_verbose,
                     help="More output (-v info, -vv debug).")(f)
    return progress_option(f)


def _set_progress(ctx: click.Context, param: click.Parameter, value: bool | None) -> None:
    from pixart_cli import progress

    obj = ctx.find_root().ensure_object(dict)
    if value is not None:
        obj["progress"] = value
    progress.configure(obj.get("progress"))   # the group's call (None) resets an earlier run's


def progress_option(f: F) -> F:
    """``--progress/--no-progress``: show (or not) progress on stderr; default: only when stderr is
    a terminal and not ``-q`` (pixart_cli.progress)."""
    return click.option("--progress/--no-progress", "progress", default=None, expose_value=False,
                        callback=_set_progress,
                        help="Progress on stderr [default: when stderr is a terminal, not with -q].")(f)


def verbosity(ctx: click.Context | None = None) -> int:
    """The group's -v/-q level (-1 quiet, 0 default, 1 info, 2 debug)."""
    ctx = ctx or click.get_current_context()
    root = ctx.find_root()
    return int((root.obj or {}).get("verbosity", 0))


def summary(message: str) -> None:
    """The one summary line a stage prints to stderr (suppressed by -q)."""
    if verbosity() >= 0:
        click.echo(message, err=True)


def argv() -> list[str]:
    """The command line, for provenance."""
    return ["pixart", *sys.argv[1:]]


def load_rig(path: str | None) -> Any:
    """Read and validate a rig file (None stays None)."""
    if path is None:
        return None
    from pixart_cli import io
    from pixart_cli.models.rig import Rig

    return io.read_model(path, Rig)


def is_tty() -> bool:
    """True when stderr is a terminal (progress bars only then; quiet under cron)."""
    return sys.stderr.isatty() and verbosity() >= 0


class FiniteFloat(click.ParamType):
    """A float option that rejects nan and +-inf (click's FloatRange lets nan through, since every
    comparison with nan is false) and, optionally, values outside ``[min, max]`` (inclusive)."""

    name = "float"

    def __init__(self, min: float | None = None, max: float | None = None,
                 min_open: bool = False) -> None:
        self.min, self.max, self.min_open = min, max, min_open

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> float:
        import math

        if isinstance(value, float) and math.isfinite(value):
            number = value
        else:
            try:
                number = float(value)
            except (TypeError, ValueError):
                self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        low_bad = self.min is not None and (number <= self.min if self.min_open
                                            else number < self.min)
        if low_bad or (self.max is not None and number > self.max):
            self.fail(f"{number:g} is not in the range {self._range_text()}", param, ctx)
        return number

    def _range_text(self) -> str:
        lo = "" if self.min is None else f"{self.min:g}{' <' if self.min_open else ' <='} "
        hi = "" if self.max is None else f" <= {self.max:g}"
        return f"{lo}x{hi}" if lo or hi else "finite"

    def __repr__(self) -> str:
        return f"FiniteFloat({self._range_text()})"


def finite_float(min: float | None = None, max: float | None = None,
                 min_open: bool = False) -> FiniteFloat:
    """A click option type: a finite float (nan and inf rejected as usage errors, exit 2), with an
    optional inclusive range ``[min, max]`` (``min_open``: min itself excluded), e.g.
    ``click.option("--height-m", type=finite_float(-10, 10))``."""
    return FiniteFloat(min, max, min_open)


def live_bus_options(f: F) -> F:
    """The live-bus options shared by ``capture`` and ``track``: --interface, --channel, --bitrate,
    --duration and --slcan-reader (choices from :data:`pixart_cli.capture.SLCAN_READERS`)."""
    from pixart_cli.capture import SLCAN_READERS

    for opt in reversed((
        click.option("--interface", metavar="NAME",
                     help="Live: a python-can interface (socketcan, slcan, virtual, pcan, kvaser, ...)."),
        click.option("--channel", metavar="CH", help="Live: channel, e.g. can0 or /dev/ttyACM0."),
        click.option("--bitrate", type=click.IntRange(min=1), metavar="BIT/S", help="Live: bus bit rate, bit/s."),
        click.option("--duration", type=finite_float(min=0, min_open=True), metavar="S",
                     help="Live: stop after S seconds."),
        click.option("--slcan-reader", type=click.Choice(SLCAN_READERS), default="chunked",
                     show_default=True, help="Live slcan: our chunked reader, or python-can's byte-at-a-time one."),
    )):
        f = opt(f)
    return f


def check_interface(interface: str) -> None:
    """UsageError unless ``interface`` is in python-can's registry (imported only for live runs)."""
    import can

    from pixart_cli.errors import UsageError

    names = sorted(can.interfaces.VALID_INTERFACES)
    if interface not in names:
        raise UsageError(f"unknown interface {interface!r}, choose one of {', '.join(names)}")


@contextlib.contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """An event set by SIGINT or SIGTERM while the block runs (a clean stop of a live run); the
    previous handlers are restored after it."""
    stop = threading.Event()
    handlers = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, old in handlers.items():
            signal.signal(sig, old)
