"""Nightly and signals (review item 7): a SIGTERM (a cron timeout, ``kill``) is recorded as SIGTERM in
the history line, not as "interrupted (SIGINT)"; a signal while the run is published (the rename of
its folder, the switch of ``current``), during retention or notify is held until the run is finished:
the history line is written, ``current`` points at a complete run, then the command stops (143).

The subprocess tests run the real CLI on a small simulated night and signal it while it sleeps at a
test hook (PIXART_NIGHTLY_HOOK) inside the pipeline or just before the switch of ``current``.
"""

from __future__ import annotations

import datetime as dt
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import orjson
import pytest

from pixart_cli import io
from pixart_cli.errors import Terminated, signal_name
from pixart_cli.models.nightly import HistoryLine
from pixart_cli.nightly import stage as nightly
from pixart_cli.nightly import store

CLI = [sys.executable, "-c", "from pixart_cli.cli import cli; cli()"]


def _history(out: Path) -> list[dict[str, Any]]:
    return [orjson.loads(x) for x in (out / store.HISTORY).read_bytes().splitlines() if x.strip()]


def test_interrupted_run_names_its_signal(tmp_path: Path) -> None:
    """The history line of a run stopped in its pipeline names the signal that stopped it."""
    for exc, want in ((Terminated(), "terminated (SIGTERM)"), (KeyboardInterrupt(), "interrupted (SIGINT)")):
        out = tmp_path / type(exc).__name__
        partial = out / "runs" / ".x.partial"
        partial.mkdir(parents=True)
        line = HistoryLine(schema_version="pixart.nightly-history/1",
                           date=dt.datetime(2026, 12, 1, tzinfo=dt.UTC).isoformat(), verdict="failed",
                           exit_code=1)
        nightly._interrupted(partial, out, line, time.monotonic(), signal_name(exc))
        (h,) = _history(out)
        assert h["reason"] == f"{want}; current left alone" and h["run_dir"] is None
        assert not partial.exists()
    assert signal_name(Terminated()) == "SIGTERM" and isinstance(Terminated(), KeyboardInterrupt)


def test_signals_held_records_and_restores() -> None:
    """Inside the held block SIGTERM and SIGINT are only recorded; the handlers come back after it."""
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    with nightly._signals_held() as held:
        os.kill(os.getpid(), signal.SIGTERM)
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)
    assert held == [signal.SIGTERM, signal.SIGINT]
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


# --- a real nightly process, signalled ---------------------------------------------------------

@pytest.fixture(scope="module")
def night(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from pixart_cli.models.rig import Rig
    from pixart_cli.simulate import stage as simulate
    from tests.conftest import SAMPLES

    root = tmp_path_factory.mktemp("nightly_signals")
    rig = io.read_model(SAMPLES / "rig.json", Rig)
    simulate.run(rig, root / "sim", presses=60, seed=31, exact=True, tilted_fraction=0.7)
    return {"root": root, "log": root / "sim" / "capture.log", "rig": root / "sim" / "rig.json"}


def _config(folder: Path, night: dict[str, Path]) -> Path:
    (folder / "logs").mkdir(parents=True)
    os.symlink(night["log"], folder / "logs" / "night.log")
    io.write_json(folder / "rig.json", orjson.loads(night["rig"].read_bytes()))
    cfg = {"schema_version": "pixart.nightly/1", "rig": "rig.json",
           "source": {"log_dir": "logs", "pattern": "*.log"}, "output": "out",
           "gates": {"max_rms_px": 0.5, "min_observations": 10}, "export_formats": ["json"]}
    io.write_json(folder / "nightly.json", cfg)
    return folder / "nightly.json"


def _signalled_run(cfg: Path, point: str, sig: int) -> tuple[int, str]:
    """Run nightly, wait until it sleeps at hook ``point``, send ``sig``; (exit code, stderr)."""
    env = {**os.environ, nightly.HOOK_ENV: f"{point}:sleep:4"}
    proc = subprocess.Popen([*CLI, "nightly", "--config", str(cfg), "-vv"], env=env,
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    assert proc.stderr is not None
    seen: list[str] = []
    try:
        for text in proc.stderr:
            seen.append(text)
            if f"test hook at {point}" in text:
                time.sleep(0.3)
                proc.send_signal(sig)
                break
        rest = proc.stderr.read()
        proc.wait(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, "".join(seen) + rest


@pytest.mark.slow
def test_sigterm_in_the_pipeline_is_recorded_as_sigterm(tmp_path: Path, night: dict[str, Path]) -> None:
    cfg = _config(tmp_path, night)
    code, err = _signalled_run(cfg, "after_capture", signal.SIGTERM)
    assert code == 143, err
    assert err.strip().splitlines()[-1] == "pixart nightly: error: terminated (SIGTERM)"
    (h,) = _history(tmp_path / "out")
    assert h["verdict"] == "failed" and h["reason"] == "terminated (SIGTERM); current left alone"
    assert not (tmp_path / "out" / "current").exists()
    assert not list((tmp_path / "out" / "runs").glob(".*.partial"))


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_while_publishing_finishes_the_run_first(tmp_path: Path, night: dict[str, Path],
                                                        sig: int) -> None:
    """A signal just before the switch of ``current``: the run is published and switched, its
    history line written (saying the signal), then the command stops with 128 + the signal."""
    cfg = _config(tmp_path, night)
    code, err = _signalled_run(cfg, "before_switch", sig)
    assert code == 128 + sig, err
    (h,) = _history(tmp_path / "out")
    name = "terminated (SIGTERM)" if sig == signal.SIGTERM else "interrupted (SIGINT)"
    assert h["verdict"] == "accepted" and f"{name} while publishing" in h["reason"], h
    run = (tmp_path / "out" / "current").resolve()
    assert run == (tmp_path / "out" / h["run_dir"]).resolve() and (run / "result.json").is_file()
    assert orjson.loads((run / "run.json").read_bytes())["verdict"] == "accepted"
    assert not list((tmp_path / "out" / "runs").glob(".*.partial"))
