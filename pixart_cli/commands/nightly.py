"""``pixart nightly --config nightly.json [--now ISO] [--force]``: one unattended recalibration (for cron).

Crontab lines (every night at 03:15; cron mails whatever is printed, and this prints only news;
a monitor's hourly check exits 4 when the store is unhealthy)::

    15 3 * * *  cd /srv/pixart && .venv/bin/pixart nightly --config nightly.json
    0 * * * *   cd /srv/pixart && .venv/bin/pixart -q nightly --config nightly.json --status

``--status [--json]``, ``--prune [--dry-run]`` and ``--use RUN`` operate on the store instead of
running a night (docs/nightly.md).
"""

from __future__ import annotations

from typing import Any

import click

from pixart_cli.commands.common import argv, input_path, summary, verbosity


@click.command("nightly")
@click.option("--config", "config_path", type=input_path(allow_dash=False), required=True,
              help="Nightly configuration (nightly.json).")
@click.option("--now", "now_text", default=None, metavar="ISO",
              help="Time to stamp the run with, or to judge --status / --prune against (ISO 8601, "
              "default: now, UTC).")
@click.option("--tail", "tail", type=click.IntRange(min=1), default=None, metavar="N",
              help="Only print the last N runs of the history (no run).")
@click.option("--force", is_flag=True,
              help="Replay the newest log even if the last run already used it (same SHA-256) or "
              "it is older (tests, replays); without it such a night fails with exit 1.")
@click.option("--status", "show_status", is_flag=True,
              help="Print the current calibration, the last runs (--tail N, default 10) and the "
              "disk used; exit 0 healthy, 4 unhealthy (does not run a night).")
@click.option("--json", "as_json", is_flag=True, help="With --status or --prune: JSON on stdout.")
@click.option("--prune", "do_prune", is_flag=True,
              help="Apply the retention rules now (does not run a night).")
@click.option("--dry-run", is_flag=True, help="With --prune: list what would go, remove nothing.")
@click.option("--use", "use_run", default=None, metavar="RUN",
              help="Point current at the accepted run RUN (a stamp or runs/<stamp>) by hand (does not run a night).")
def command(config_path: str, now_text: str | None, tail: int | None, force: bool,
            show_status: bool, as_json: bool, do_prune: bool, dry_run: bool,
            use_run: str | None) -> None:
    """Capture, filter, merge, solve from the last accepted calibration and gate the result.

    Accepted: the run is written into OUTPUT/runs/<UTC stamp>/ and OUTPUT/current switches to it.
    Rejected: current stays. Each run appends a line to OUTPUT/history.jsonl. Silent on success
    (use -v) except for news: a camera that moved. A replayed log the last run already used (or
    an older one) is not calibrated again: that night fails (stale) unless --force.

    \b
    Exit codes of a night:
      0 accepted
      4 rejected (a gate failed; current kept)
      1 failed to run (no new log, bus, lock held, disk; a history line says why)
      3 invalid config (schema, unknown export format)
      2 usage error (bad option; --use of a run that is not an accepted one)
    --status: 0 healthy; 4 the last run was not accepted, none ran within
    expect_every_h hours, or no usable current. --prune, --use: 0 done, 1 lock held.
    """
    import logging
    from pathlib import Path

    from pixart_cli import io
    from pixart_cli.models.nightly import NightlyConfig
    from pixart_cli.nightly import stage as nightly

    config = io.read_model(config_path, NightlyConfig)
    config_dir = Path(config_path).resolve().parent
    output = nightly.resolve(config_dir, config.output)
    modes = [m for m, on in (("--status", show_status), ("--prune", do_prune),
                             ("--use", use_run is not None)) if on]
    _check_modes(modes, as_json, dry_run, force)
    if modes:
        _operate(modes[0], config, output, _parse_now(now_text), tail, as_json, dry_run, use_run)
        return
    if tail is not None:
        for text in nightly.history_tail(output, tail):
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


def _check_modes(modes: list[str], as_json: bool, dry_run: bool, force: bool) -> None:
    from pixart_cli.errors import UsageError

    if len(modes) > 1:
        raise UsageError(f"{' and '.join(modes)}: give one of them")
    if as_json and modes[:1] not in (["--status"], ["--prune"]):
        raise UsageError("--json goes with --status or --prune")
    if dry_run and modes[:1] != ["--prune"]:
        raise UsageError("--dry-run goes with --prune")
    if force and modes:
        raise UsageError(f"--force goes with a night, not {modes[0]}")


def _operate(mode: str, config: Any, output: Any, now: Any, tail: int | None, as_json: bool,
             dry_run: bool, use_run: str | None) -> None:
    """--status (exit 4 unhealthy), --prune [--dry-run], --use RUN."""
    import datetime as dt

    from pixart_cli import io
    from pixart_cli.errors import GateFailed
    from pixart_cli.nightly import ops

    now = now or dt.datetime.now(dt.UTC)
    if mode == "--status":
        doc = ops.status(config, output, now, tail or 10)
        if as_json:
            click.echo(io.dump_json(doc).decode(), nl=False)
        elif verbosity() >= 0 or not doc["healthy"]:
            click.echo("\n".join(ops.status_text(doc)))
        if not doc["healthy"]:
            raise GateFailed(f"nightly: {output}: unhealthy: {'; '.join(doc['problems'])}")
    elif mode == "--prune":
        items = ops.prune(config, output, now, dry_run)
        if as_json:
            click.echo(io.dump_json({"dry_run": dry_run, "pruned": [i.model_dump() for i in items],
                                     "bytes": sum(i.bytes for i in items)}).decode(), nl=False)
        else:
            verb = "would remove" if dry_run else "removed"
            for i in items:
                click.echo(f"{verb} {i.what} {i.run_dir} ({i.why}, {i.bytes / 1e6:.1f} MB)")
            summary(f"nightly: prune: {verb} {len(items)} items, "
                    f"{sum(i.bytes for i in items) / 1e6:.1f} MB")
    else:
        assert use_run is not None
        line = ops.use(config, output, use_run, now)
        summary(f"nightly: {line.reason}")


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
