"""Option bundles and helpers shared by the stage commands (click only at import time)."""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any, TypeVar

import click

F = TypeVar("F", bound=Callable[..., Any])


def rig_option(required: bool = True) -> Callable[[F], F]:
    """``--rig RIG``: the rig description file."""
    return click.option("--rig", "rig_path", type=click.Path(dir_okay=False, allow_dash=True),
                        required=required, help="Rig description (rig.json).")


def output_option(help_text: str = "Output file ('-' for stdout).") -> Callable[[F], F]:
    """``-o/--output FILE``."""
    return click.option("-o", "--output", "output", type=click.Path(allow_dash=True), required=True,
                        help=help_text)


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
