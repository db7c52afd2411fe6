"""``pixart nightly --config nightly.json [--now ISO] [--force]``: one unattended recalibration (for cron).

Crontab line (every night at 03:15; cron mails whatever is printed, and this prints only news)::

    15 3 * * *  cd /srv/pixart && .venv/bin/pixart nightly --config nightly.json
"""

from __future__ import annotations

from typing import Any

import click

from pixart_cli.commands.common import argv, summary, verbosity


@click.command("nightly")
@click.option("--config", "config_path", type=click.Path(dir_okay=False), required=True,
              help="Nightly configuration (nightly.json).")
@click.option("--now", "now_text", default=None, metavar="ISO",
              help="Time to stamp the run with (ISO 8601, default: now, UTC).")
@click.option("--tail", "tail", type=click.IntRange(min=1), default=None, metavar="N",
              help="Only print the last N runs of the history (no run).")
@click.option("--force", is_flag=True,
              help="Replay the newest log even if the last run already used it (same SHA-256) or "
              "it is older (tests, replays); without it such a night fails with exit 1.")
def command(config_path: str, now_text: str | None, tail: int | None, force: bool) -> None:
    """Capture, filter, merge, solve from the last accepted calibration and gate the result.

    Accepted: the run is written into OUTPUT/runs/<UTC stamp>/ and OUTPUT/current switches to it.
    Rejected: current stays. Each run appends a line to OUTPUT/history.jsonl. Silent on success
    (use -v) except for news: a camera that moved. A replayed log the last run already used (or
    an older one) is not calibrated again: that night fails (stale) unless --force.

    \b
    Exit codes:
      0 accepted
      4 rejected (a gate failed; current kept)
      1 failed to run (no new log, bus, lock held, disk; a history line says why)
      3 invalid config (schema, unknown export format)
      2 usage error (bad option)
    """
    import logging
    from pathlib import Path

    from pixart_cli import io
    from pixart_cli.models.nightly import NightlyConfig
    from pixart_cli.nightly import stage as nightly

    config = io.read_model(config_path, NightlyConfig)
    config_dir = Path(config_path).resolve().parent
    if tail is not None:
        for text in nightly.history_tail(nightly.resolve(config_dir, config.output), tail):
            click.echo(text)
        return
    _check_formats(config_path, config.export_formats)
    now = _parse_now(now_text)
    logger = logging.getLogger("pixart_cli")
    level = logger.level
    if verbosity() == 0:  # cron: the stages' warnings stay in the run folder, out of the mail
        logger.setLevel(logging.ERROR)
    try:
        outcome = nightly.run(config, config_dir, now=now, argv=argv(), force=force)
    finally:
        logger.setLevel(level)
    _report(outcome)


def _check_formats(config_path: str, formats: list[str]) -> None:
    from pixart_cli.errors import InvalidInput
    from pixart_cli.export.stage import FORMATS

    for i, fmt in enumerate(formats):
        if fmt not in FORMATS:
            raise InvalidInput(f"{config_path}: export_formats[{i}]: unknown export format {fmt!r}, "
                               f"choose one of {', '.join(FORMATS)}")


def _parse_now(text: str | None) -> Any:
    import datetime as dt

    from pixart_cli.errors import UsageError

    if text is None:
        return None
    try:
        now = dt.datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        raise UsageError(f"--now: expected an ISO 8601 time, got {text!r}") from None
    return now if now.tzinfo else now.replace(tzinfo=dt.UTC)


def _report(outcome: Any) -> None:
    """News always (unless -q); the rejection as the error line (exit 4); a summary with -v."""
    from pixart_cli.errors import GateFailed

    line = outcome.line
    if verbosity() >= 0:
        for news in outcome.news:
            click.echo(f"pixart nightly: {news}", err=True)
    if line.verdict == "rejected":
        kept = f"current still {line.previous}" if line.previous else "no current calibration yet"
        raise GateFailed(f"{outcome.output / line.run_dir}: rejected: {line.reason} ({kept})")
    if verbosity() >= 1:
        rms = "-" if line.rms_px is None else f"{line.rms_px:.3f}"
        summary(f"nightly: accepted {line.run_dir}, RMS {rms} px, {line.n_presses} presses, moved "
                f"[{', '.join(line.moved)}] -> {outcome.output / 'current'}")
