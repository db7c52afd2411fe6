"""The ``pixart`` command: a click group whose subcommands load lazily.

Each stage's command lives in ``pixart_cli/commands/<name>.py`` as ``command``; only click is
imported here, so ``pixart --help`` does not pay for numpy, scipy, cv2 or python-can.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import signal
import sys
import types
import warnings
from collections.abc import Iterator
from typing import Any

import click

from pixart_cli import __version__
from pixart_cli.commands.common import global_options, setup_logging
from pixart_cli.errors import EXIT_RUNTIME, PixartError, Terminated
from pixart_cli.heap import gc_policy

# One BLAS thread unless the user asks for more: every matrix of the pipeline is small (the
# largest, the 64-camera reduced system, is ~700 x 700), the solver already runs single-threaded
# (solver/lm.py), and OpenBLAS's idle workers spinning after each small call outside it cost
# ~0.2 s of CPU of a 0.7 s sample solve on 2 cores. Set before numpy is first imported (the
# commands import it lazily); an explicit OPENBLAS_NUM_THREADS wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# No pydantic plugins (observability hooks found through package entry points): the scan of every
# installed distribution's metadata for them costs ~30 ms of each command's start-up.
os.environ.setdefault("PYDANTIC_DISABLE_PLUGINS", "__all__")


def _no_plugin_loader() -> None:
    """With plugins disabled that way, pydantic's plugin loader finds none, yet importing it imports
    importlib.metadata (and with it email, zipfile, csv, socket): ~16 ms of CPU of every command
    that builds a model. The loader's one function pydantic calls (``get_plugins``, when a model's
    validator is made) is answered here with what it would return: no plugins; any other name
    asked of it loads the real loader in its place. Any other setting of PYDANTIC_DISABLE_PLUGINS
    (a list of names, or empty to allow plugins) keeps the real loader, as does a process that
    imported it before this module."""
    name = "pydantic.plugin._loader"
    if os.environ.get("PYDANTIC_DISABLE_PLUGINS") != "__all__" or name in sys.modules:
        return
    loader = types.ModuleType(name, "No pydantic plugins (PYDANTIC_DISABLE_PLUGINS=__all__); "
                              "stands in for pydantic's loader, see pixart_cli.cli.")

    def real(attr: str) -> Any:
        if attr.startswith("__"):       # the import system's questions (__path__, ...)
            raise AttributeError(attr)
        if sys.modules.get(name) is loader:
            del sys.modules[name]
        return getattr(importlib.import_module(name), attr)

    loader.get_plugins = lambda: ()     # type: ignore[attr-defined]
    loader.__getattr__ = real           # type: ignore[method-assign]
    sys.modules[name] = loader


_no_plugin_loader()

# name -> module under pixart_cli.commands; the order is the pipeline's.
COMMANDS: dict[str, str] = {
    "simulate": "simulate",
    "capture": "capture",
    "filter": "filter",
    "merge": "merge",
    "job": "job",
    "solve": "solve",
    "export": "export",
    "report": "report",
    "localize": "localize",
    "plan": "plan",
    "track": "track",
    "nightly": "nightly",
    "dbc": "dbc",
    "validate": "validate",
    "schema": "schema",
}


class LazyGroup(click.Group):
    """Loads a subcommand's module only when it is listed in help or invoked; maps errors to exits."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        mod = COMMANDS.get(cmd_name)
        if mod is None:
            return None
        module = importlib.import_module(f"pixart_cli.commands.{mod}")
        command: click.Command = module.command
        if not any(p.name == "verbose" for p in command.params):
            global_options(command)    # -v/-vv/-q after the subcommand too
        return command

    def main(self, *args: Any, **kwargs: Any) -> Any:
        with gc_policy():       # from the parse of the command line (which imports the command) on
            return super().main(*args, **kwargs)

    def invoke(self, ctx: click.Context) -> Any:
        try:
            with warnings.catch_warnings(), _terminate_as_interrupt():
                warnings.showwarning = _log_warning
                return super().invoke(ctx)
        except PixartError as exc:
            _fail(ctx, str(exc), exc.exit_code)
        except (click.ClickException, click.exceptions.Exit, click.Abort, SystemExit):
            raise
        except Terminated:
            _fail(ctx, "terminated (SIGTERM)", 128 + signal.SIGTERM)
        except KeyboardInterrupt:
            _fail(ctx, "interrupted", 130)
        except Exception as exc:  # a bug, not a user error: one line, traceback with -vv
            if (ctx.obj or {}).get("verbosity", 0) >= 2:
                import traceback

                traceback.print_exc()
            _fail(ctx, f"internal error: {type(exc).__name__}: {exc} (run with -vv for the traceback)",
                  EXIT_RUNTIME)


@contextlib.contextmanager
def _terminate_as_interrupt() -> Iterator[None]:
    """SIGTERM raises :class:`Terminated` while a command runs, unless the command installs its own
    handler (live capture and track stop cleanly on it) or SIGTERM was ignored by the caller."""
    def raise_terminated(signum: int, frame: Any) -> None:
        raise Terminated
    try:
        old = signal.getsignal(signal.SIGTERM)
        if old is not signal.SIG_DFL:
            yield
            return
        signal.signal(signal.SIGTERM, raise_terminated)
    except ValueError:      # not the main thread (a command invoked from a test's thread)
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _log_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                 file: Any = None, line: str | None = None) -> None:
    """Python warnings (numpy's RuntimeWarnings on overflowing input) go to the debug log (-vv),
    not raw to stderr: what a user must know is said by the stage's own one-line messages."""
    import logging

    logging.getLogger("pixart_cli").debug("%s:%d: %s: %s", filename, lineno, category.__name__, message)


def _fail(ctx: click.Context, message: str, code: int) -> None:
    sub = ctx.invoked_subcommand
    prefix = f"pixart {sub}" if sub else "pixart"
    click.echo(f"{prefix}: error: {message}", err=True)
    ctx.exit(code)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="pixart")
@global_options
@click.pass_context
def cli(ctx: click.Context) -> None:
    """Calibrate a ceiling array of PixArt IR point cameras from their raw CAN stream.

    Pipeline: simulate | capture -> filter -> merge -> job -> solve -> export / report; nightly runs
    it unattended. Exit codes: 0 ok, 1 runtime failure, 2 usage, 3 invalid input, 4 solve failed or
    quality gate not met.
    """
    obj = ctx.ensure_object(dict)
    obj.setdefault("verbosity", 0)     # -v / -q (global_options) have set it already when given
    setup_logging(obj["verbosity"])


def main() -> None:  # pragma: no cover - console entry point
    cli()
