"""Exception hierarchy of pixart_cli and the fixed exit code of each class.

Exit codes (documented in README.md):

=== =========================================================
0  success
1  runtime failure (a bus vanished, an output not writable, ...)
2  usage error (bad option or combination of options)
3  invalid input (a file fails its schema or cannot be parsed)
4  solve failed, or a quality gate was not met
130 interrupted by SIGINT (Ctrl-C) before the work was done (143: by SIGTERM); a capture replay
   keeps what it read, its trailer saying ``stop_reason: signal``
=== =========================================================
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_RUNTIME = 1
EXIT_USAGE = 2
EXIT_INVALID_INPUT = 3
EXIT_GATE = 4
EXIT_INTERRUPTED = 130
"""128 + SIGINT; a stop by another signal exits 128 + its number (SIGTERM: 143)."""


class PixartError(Exception):
    """Base class of every error that reaches the user as one line and an exit code."""

    exit_code: int = EXIT_RUNTIME

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message

    def __str__(self) -> str:
        return self.message


class RuntimeFailure(PixartError):
    """Something outside the input failed: a bus, a device, the disk."""

    exit_code = EXIT_RUNTIME


class UsageError(PixartError):
    """Options that do not fit together or a value out of range."""

    exit_code = EXIT_USAGE


class InvalidInput(PixartError):
    """A file that cannot be parsed or fails its schema. The message names file and place."""

    exit_code = EXIT_INVALID_INPUT


class UnsupportedInput(InvalidInput):
    """A valid-looking input that uses a feature this tool does not support (named in the message)."""


class SolveFailed(PixartError):
    """The solver could not produce a calibration (diverged, disconnected cameras, no data)."""

    exit_code = EXIT_GATE


class GateFailed(PixartError):
    """A calibration was produced but a quality gate rejected it. The result is still written."""

    exit_code = EXIT_GATE


class Interrupted(PixartError):
    """A signal (SIGINT, SIGTERM) stopped the work before it was done: exit 128 + the signal's number."""

    exit_code = EXIT_INTERRUPTED

    def __init__(self, message: str, signum: int = 2) -> None:
        super().__init__(message)
        self.exit_code = 128 + int(signum)


class Terminated(KeyboardInterrupt):
    """SIGTERM (a cron timeout, ``kill``) raised like Ctrl-C, so the same clean-up runs: temporary
    files removed, nothing on disk replaced, nightly's run undone; exit 143 (raised by the CLI's
    SIGTERM handler, pixart_cli/cli.py)."""

    signum = 15


def signal_name(exc: BaseException) -> str:
    """The signal a KeyboardInterrupt stands for: ``SIGTERM`` for :class:`Terminated`, else ``SIGINT``."""
    return "SIGTERM" if isinstance(exc, Terminated) else "SIGINT"
