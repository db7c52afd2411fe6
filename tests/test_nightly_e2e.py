"""pixart nightly end to end on simulated nights of one simulated rig.

The rig: the lab's four ceiling cameras, each displaced from the nominal layout by ~3 cm (the
truth), bench-calibrated intrinsics (held fixed) and measured camera heights (pose prior sigma 3 mm on
z, 10 cm on x and y). 100 presses (70 % tilted) pin the relative camera positions to ~1 mm
(the solve's pose sigmas with the frame's own uncertainty removed), so a 2 cm knock is ~14 sigma.
One baseline night is solved once per module; every test copies its output folder.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pytest

from pixart_cli import geometry, io
from pixart_cli.models.nightly import NightlyConfig
from pixart_cli.models.result import Result
from pixart_cli.models.rig import Rig
from pixart_cli.nightly import stage as nightly
from pixart_cli.nightly import store
from tests.conftest import SAMPLES, run_cli

pytestmark = pytest.mark.slow

CLI = [sys.executable, "-c", "from pixart_cli.cli import cli; cli()"]
PRESSES = 100


def _rigs() -> tuple[Rig, Rig, Rig]:
    """(true rig, the rig the lab wrote with measured heights, the true rig with cam02 knocked 2 cm)."""
    rig = io.read_model(SAMPLES / "rig.json", Rig)
    rng = np.random.default_rng(1)
    true = rig.model_copy(deep=True)
    for c in true.cameras:
        assert c.pose_guess is not None
        T = geometry.parse_transform(c.pose_guess.value)
        T[:3, 3] += rng.normal(0, 0.03, 3)
        c.pose_guess.value = geometry.format_transform(T, 6)
    lab = rig.model_copy(deep=True)
    for c, t in zip(lab.cameras, true.cameras, strict=True):
        assert c.pose_guess is not None and t.pose_guess is not None
        T = geometry.parse_transform(c.pose_guess.value)
        T[2, 3] = geometry.parse_transform(t.pose_guess.value)[2, 3]   # measured height
        c.pose_guess.value = geometry.format_transform(T, 6)
        c.pose_guess.sigma_m = [0.1, 0.1, 0.003]
        c.fixed = ["alpha", "beta", "fu", "fv", "u0", "v0"]           # bench intrinsics
    knocked = true.model_copy(deep=True)
    g = knocked.cameras[2].pose_guess
    assert g is not None
    T = geometry.parse_transform(g.value)
    T[0, 3] += 0.02
    g.value = geometry.format_transform(T, 6)
    return true, lab, knocked


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Simulated nights (capture logs) and an output folder holding one accepted baseline night."""
    from pixart_cli.simulate import stage as simulate

    root = tmp_path_factory.mktemp("nightly")
    true, lab, knocked = _rigs()
    io.write_model(root / "rig.json", lab)
    nights = {"base": (true, PRESSES, 0.4), "clean": (true, PRESSES, 0.4),
              "moved": (knocked, PRESSES, 0.4), "short": (true, 6, 0.4), "noisy": (true, PRESSES, 2.0)}
    logs = {}
    for i, (name, (rig, presses, noise)) in enumerate(nights.items()):
        simulate.run(rig, root / name, presses=presses, seed=20 + i, exact=True, noise_px=noise,
                     tilted_fraction=0.7)
        logs[name] = root / name / "capture.log"
    base = root / "base_run"
    cfg = _config(base, root / "rig.json", logs["base"])
    run_cli(["nightly", "--config", str(cfg), "--now", "2026-12-01T03:15:00Z"])
    assert (base / "out" / "current").is_symlink()
    return {"root": root, "logs": logs, "base": base}


def _config(folder: Path, rig: Path, log: Path, name: str = "nightly.json", **over: Any) -> Path:
    """A config ``name`` in ``folder`` replaying ``log`` into folder/out (paths relative to it)."""
    if not (folder / "logs").exists():
        (folder / "logs").mkdir(parents=True)
        shutil.copy(rig, folder / "rig.json")
        os.symlink(log, folder / "logs" / "night.log")
    cfg = {"schema_version": "pixart.nightly/1", "rig": "rig.json",
           "source": {"log_dir": "logs", "pattern": "*.log"}, "output": "out",
           "gates": {"max_rms_px": 0.5, "min_observations": 10}, "export_formats": ["json"],
           **over}
    NightlyConfig.model_validate(cfg)
    io.write_json(folder / name, cfg)
    return folder / name


def _night(world: dict[str, Any], tmp_path: Path, night: str, **over: Any) -> Path:
    """tmp_path holding a copy of the baseline output and a config replaying ``night``."""
    shutil.copytree(world["base"] / "out", tmp_path / "out", symlinks=True)
    return _config(tmp_path, world["root"] / "rig.json", world["logs"][night], **over)


def _history(out: Path) -> list[dict[str, Any]]:
    return [orjson.loads(x) for x in (out / "history.jsonl").read_bytes().splitlines() if x.strip()]


def _current_ok(out: Path) -> Path:
    """current resolves to a complete accepted run folder; returns that folder."""
    run = (out / "current").resolve()
    result = io.read_model(run / "result.json", Result)
    assert result.verdict.status == "accepted"
    assert orjson.loads((run / "run.json").read_bytes())["verdict"] == "accepted"
    assert not (run / "nightly.json").exists()     # the run's line is run.json, not a config
    return run


def test_clean_night_is_accepted_with_no_camera_flagged(world: dict[str, Any], tmp_path: Path) -> None:
    cfg = _night(world, tmp_path, "clean")
    before = (tmp_path / "out" / "current").resolve().name
    res = run_cli(["nightly", "--config", str(cfg)])
    assert res.output.strip() == ""          # quiet on success: cron mails nothing
    out = tmp_path / "out"
    run = _current_ok(out)
    assert run.name != before and (run / "export" / "json").is_dir()
    for name in ("raw.json", "blinks.json", "sets.json", "job.json", "result.json"):
        assert (run / name).is_file()
    lines = _history(out)
    assert [h["verdict"] for h in lines] == ["accepted", "accepted"]
    last = lines[-1]
    assert last["moved"] == [] and last["previous"] == f"runs/{before}"
    assert len(last["cameras"]) == 4
    # same rig, new noise: every camera within a few relative sigmas and a few mm
    assert all(d["significance"] < 4 and d["drift_mm"] < 5 for d in last["cameras"])
    # the log's identity is recorded (checked against hashlib on the file itself)
    logfile = tmp_path / "logs" / "night.log"
    assert last["source_file"]["sha256"] == hashlib.sha256(logfile.read_bytes()).hexdigest()
    assert last["source_file"]["size"] == logfile.stat().st_size
    # the logger died: the next night finds the same log; it is refused, not re-accepted at 0 mm
    res = run_cli(["nightly", "--config", str(cfg)], expect=1)
    assert f"no new log in {tmp_path / 'logs'} since {last['date']} (newest: night.log)" in res.output
    assert (out / "current").resolve() == run
    stale = _history(out)[-1]
    assert stale["verdict"] == "failed" and stale["stale"] and stale["run_dir"] is None
    assert stale["source_file"] == last["source_file"]


def test_knocked_camera_is_reported_by_name_and_only_it(world: dict[str, Any],
                                                        tmp_path: Path) -> None:
    cfg = _night(world, tmp_path, "moved", keep_raw=False)
    res = run_cli(["nightly", "--config", str(cfg)])
    assert "camera cam02 moved" in res.output     # news even though the solve is good
    assert "cam00" not in res.output and "cam01" not in res.output and "cam03" not in res.output
    last = _history(tmp_path / "out")[-1]
    assert last["verdict"] == "accepted" and last["moved"] == ["cam02"]
    d = {x["camera"]: x for x in last["cameras"]}
    # the knock was 20 mm along x: the aligned change must say so within the ~2-3 mm noise
    assert 15 < d["cam02"]["drift_mm"] < 26 and not d["cam02"]["in_alignment"]
    # README / docs figure (bench/figures.py collects FIGURE lines from `pytest -s`)
    print(f"FIGURE nightly_knocked: {d['cam02']['significance']:.1f} sigma, {d['cam02']['drift_mm']:.1f} mm")
    assert all(d[c]["drift_mm"] < 5 for c in ("cam00", "cam01", "cam03"))
    run = _current_ok(tmp_path / "out")
    assert not (run / "raw.json").exists() and (run / "blinks.json").is_file()   # keep_raw false


@pytest.mark.parametrize("night,gate", [("short", "min_observations"), ("noisy", "max_rms_px")])
def test_poor_night_is_rejected_and_current_kept(world: dict[str, Any], tmp_path: Path,
                                                 night: str, gate: str) -> None:
    cfg = _night(world, tmp_path, night)
    out = tmp_path / "out"
    before = os.readlink(out / "current")
    res = run_cli(["nightly", "--config", str(cfg)], expect=4)
    assert "rejected" in res.output and "current still" in res.output
    assert os.readlink(out / "current") == before
    _current_ok(out)
    last = _history(out)[-1]
    assert last["verdict"] == "rejected" and last["exit_code"] == 4 and gate in last["failed_gates"]
    assert last["moved"] == []                  # a poor solve's drift is not reported as news
    assert orjson.loads((out / last["run_dir"] / "run.json").read_bytes()) == last


def _wait_for_lock(path: Path, pid: int, timeout: float = 60.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if path.exists() and path.read_bytes().strip():
            if orjson.loads(path.read_bytes()).get("pid") == pid:
                return
        time.sleep(0.05)
    raise AssertionError("the first run never took the lock")


def test_overlapping_runs_refuse_or_wait_and_corrupt_nothing(world: dict[str, Any],
                                                             tmp_path: Path) -> None:
    cfg = _night(world, tmp_path, "clean")
    out = tmp_path / "out"
    env = {**os.environ, nightly.HOOK_ENV: "locked:sleep:4"}
    first = subprocess.Popen([*CLI, "nightly", "--config", str(cfg)], env=env,
                             stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_lock(out / store.LOCK, first.pid)
        res = run_cli(["nightly", "--config", str(cfg)], expect=1)   # refuses at once, cleanly
        assert "holds the lock" in res.output and f"pid {first.pid}" in res.output
        waiting = _config(tmp_path, world["root"] / "rig.json", world["logs"]["clean"],
                          name="waiting.json", lock_wait_s=300)
        # waits for the first, then runs (the same log again: --force, else it is refused as stale)
        run_cli(["nightly", "--config", str(waiting), "--force"])
    finally:
        first.wait(timeout=300)
    assert first.returncode == 0, first.stderr.read() if first.stderr else ""
    lines = _history(out)
    assert [h["verdict"] for h in lines] == ["accepted"] * 3    # baseline, first, waiting
    runs = [h["run_dir"] for h in lines]
    assert len(set(runs)) == 3 and all((out / r / "result.json").is_file() for r in runs)
    assert (out / "current").resolve() == (out / runs[-1]).resolve()
    _current_ok(out)
    assert not list((out / "runs").glob(".*.partial"))


@pytest.mark.parametrize("point", ["after_solve", "before_switch"])
def test_killed_run_leaves_current_valid_and_its_lock_is_taken_over(
        world: dict[str, Any], tmp_path: Path, point: str) -> None:
    cfg = _night(world, tmp_path, "clean")
    out = tmp_path / "out"
    before = os.readlink(out / "current")
    env = {**os.environ, nightly.HOOK_ENV: f"{point}:kill"}
    proc = subprocess.run([*CLI, "nightly", "--config", str(cfg)], env=env, capture_output=True,
                          timeout=300)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode(errors="replace")
    assert os.readlink(out / "current") == before
    _current_ok(out)
    assert len(_history(out)) == 1              # the killed run wrote no history line
    dead = orjson.loads((out / store.LOCK).read_bytes())
    assert dead["pid"] != os.getpid() and dead["host"]  # the dead run's content remains
    run_cli(["nightly", "--config", str(cfg)])       # the next night takes the stale lock over
    last = _history(out)[-1]
    assert last["verdict"] == "accepted" and last["stale_lock"].startswith(f"pid {dead['pid']} ")
    _current_ok(out)
    assert (out / store.LOCK).read_bytes() == b""   # released cleanly this time


def _put_log(folder: Path, src: Path | None) -> None:
    """Tonight's log in folder/logs: a fresh copy of ``src`` (new mtime), or an empty file."""
    logs = folder / "logs"
    for p in logs.iterdir():
        p.unlink()
    if src is None:
        (logs / "night.log").write_bytes(b"")
    else:
        shutil.copyfile(src, logs / "night.log")


def _status_code(cfg: Path, now: str) -> int:
    from click.testing import CliRunner

    from pixart_cli.cli import cli

    res = CliRunner().invoke(cli, ["nightly", "--config", str(cfg), "--status", "--json", "--now",
                                   now], catch_exceptions=False)
    doc = orjson.loads(res.stdout)
    assert doc["healthy"] == (res.exit_code == 0) and res.exit_code in (0, 4)
    return res.exit_code


def test_a_year_of_nights_in_sequence_retention_status_alerts(world: dict[str, Any],
                                                              tmp_path: Path) -> None:
    """clean, knocked camera, noisy, thin, empty, crash mid-run, clean again: retention keeps
    exactly what it promises (after accepted nights only), --status exits 0 / 4 as documented,
    the notify command gets every alert with its summary, and current always validates."""
    (tmp_path / "notified").mkdir()
    cmd = ('n=$(ls notified/*.json 2>/dev/null | wc -l); cat > notified/$n.json; '
           'env | grep ^PIXART_NIGHTLY_ | sort > notified/$n.env')
    cfg = _night(world, tmp_path, "clean",
                 retention={"keep_accepted": 2, "keep_rejected": 1, "keep_raw_days": 1.5},
                 notify={"on": ["rejected", "drift", "error", "stale"], "command": cmd})
    out = tmp_path / "out"
    base = _current_ok(out).name
    logs = world["logs"]

    def night(day: int, log: Path | None, expect: int, **env: str) -> dict[str, Any]:
        _put_log(tmp_path, log)
        now = f"2026-12-{day:02d}T03:15:00Z"
        if env:
            proc = subprocess.run([*CLI, "nightly", "--config", str(cfg), "--now", now],
                                  env={**os.environ, **env}, capture_output=True, timeout=600)
            assert proc.returncode == expect, proc.stderr.decode(errors="replace")
        else:
            run_cli(["nightly", "--config", str(cfg), "--now", now], expect=expect)
        _current_ok(out)
        return _history(out)[-1]

    def runs() -> list[str]:
        return sorted(p.name for p in (out / "runs").iterdir())

    def alerts() -> list[tuple[dict[str, Any], dict[str, str]]]:
        found = []
        for k in range(len(list((tmp_path / "notified").glob("*.json")))):
            env = (tmp_path / "notified" / f"{k}.env").read_text().splitlines()
            found.append((orjson.loads((tmp_path / "notified" / f"{k}.json").read_bytes()),
                          dict(x.split("=", 1) for x in env)))
        return found

    clean = night(2, logs["clean"], 0)
    assert clean["pruned"] == [] and alerts() == []      # two accepted runs: within keep_accepted
    assert clean["disk_bytes"] == store.disk_bytes(out / clean["run_dir"]) - (
        out / clean["run_dir"] / "run.json").stat().st_size
    assert _status_code(cfg, "2026-12-02T04:00:00Z") == 0

    moved = night(3, logs["moved"], 0)
    assert moved["moved"] == ["cam02"]
    assert moved["pruned"] == [{"run_dir": f"runs/{base}", "what": "run", "bytes": moved["pruned"][0][
        "bytes"], "why": "keep_accepted 2"}] and moved["pruned"][0]["bytes"] > 1_000_000
    assert runs() == sorted([clean["run_dir"][5:], moved["run_dir"][5:]])
    ((doc, env),) = alerts()
    assert doc["events"] == ["drift"] and env["PIXART_NIGHTLY_MOVED"] == "cam02"
    d = {x["camera"]: x for x in moved["cameras"]}["cam02"]
    assert f"camera cam02 moved {d['drift_mm']:.1f} mm / {d['drift_deg']:.2f} deg " \
        f"({d['significance']:.1f} sigma, sigma {d['sigma_mm']:.1f} mm" in env["PIXART_NIGHTLY_SUMMARY"]
    assert 0.5 < d["sigma_mm"] < 3.0           # the two nights' combined relative sigma (~1.4 mm)
    assert env["PIXART_NIGHTLY_RUN_PATH"] == str(out / moved["run_dir"])
    assert orjson.loads((out / moved["run_dir"] / "run.json").read_bytes()) == moved
    html = (out / moved["run_dir"] / "report.html").read_text()
    assert "<h2 id='trend'>" in html and html.count("position trend") == 4
    # the trend's numbers: last night's cam02 sits 20 mm along -x of tonight's (the knock was +x)
    gates = io.read_model(cfg, NightlyConfig).gates
    trend = nightly._trend(out, io.read_model(out / moved["run_dir"] / "result.json", Result), gates)
    assert trend is not None
    label = clean["run_dir"][5:20]       # the clean night (called now, the trend has this one too)
    rows = {c: {r[0]: r for r in trend[c]} for c in trend}
    _, off, sig = rows["cam02"][label]
    assert trend["cam02"][-1][0] == "tonight" and trend["cam02"][-1][1] == [0, 0, 0]
    assert -26 < off[0] < -15 and abs(off[1]) < 5 and abs(off[2]) < 5 and 0.1 < sig[0] < 3
    assert all(np.linalg.norm(rows[c][label][1]) < 5 for c in ("cam00", "cam01", "cam03"))
    print(f"\nknocked night: cam02 {d['drift_mm']} mm / {d['drift_deg']} deg, {d['significance']} "
          f"sigma, combined sigma {d['sigma_mm']} mm / {d['sigma_deg']} deg; trend x offset "
          f"{off[0]:.1f} +- {sig[0]:.1f} mm; run folder {moved['disk_bytes'] / 1e6:.1f} MB; "
          f"pruned {moved['pruned'][0]['bytes'] / 1e6:.1f} MB")

    noisy = night(4, logs["noisy"], 4)
    thin = night(5, logs["short"], 4)
    assert noisy["verdict"] == thin["verdict"] == "rejected" and noisy["pruned"] == thin["pruned"] == []
    assert _status_code(cfg, "2026-12-05T04:00:00Z") == 4
    empty = night(6, None, 1)
    assert empty["verdict"] == "failed" and "no frames" in empty["reason"] and empty["pruned"] == []
    assert [a[0]["events"] for a in alerts()] == [["drift"], ["rejected"], ["rejected"], ["error"]]
    assert alerts()[3][1]["PIXART_NIGHTLY_EXIT_CODE"] == "1"
    assert runs() == sorted(h[5:] for h in (clean["run_dir"], moved["run_dir"], noisy["run_dir"],
                                            thin["run_dir"], empty["run_dir"]))   # no prune yet

    crashed = night(7, logs["clean"], -signal.SIGKILL, **{nightly.HOOK_ENV: "after_solve:kill"})
    assert crashed == empty                            # no history line, no alert
    assert len(alerts()) == 4 and _status_code(cfg, "2026-12-07T04:00:00Z") == 4
    partial = [n for n in runs() if n.endswith(".partial")]
    assert len(partial) == 1

    again = night(8, logs["clean"], 0)                 # cam02 is back where it was: news again
    assert again["moved"] == ["cam02"] and [a[0]["events"] for a in alerts()][-1] == ["drift"]
    pruned = {(p["run_dir"], p["what"], p["why"]) for p in again["pruned"]}
    assert pruned == {(clean["run_dir"], "run", "keep_accepted 2"),
                      (noisy["run_dir"], "run", "keep_rejected 1"),
                      (thin["run_dir"], "run", "keep_rejected 1"),
                      (moved["run_dir"], "raw", "keep_raw_days 1.5"),
                      (empty["run_dir"], "raw", "keep_raw_days 1.5")}
    # kept: the last two accepted runs, the newest failed / rejected one, the crash's partial folder
    assert runs() == sorted([moved["run_dir"][5:], again["run_dir"][5:], empty["run_dir"][5:],
                             partial[0]])
    assert not (out / moved["run_dir"] / "raw.json").exists()
    assert (out / moved["run_dir"] / "result.json").is_file()
    assert (out / again["run_dir"] / "raw.json").is_file()
    assert _current_ok(out).name == again["run_dir"][5:]
    assert _status_code(cfg, "2026-12-08T04:00:00Z") == 0
    assert _status_code(cfg, "2026-12-09T06:00:00Z") == 4        # 26 h 45 min later: overdue
    print(f"last night pruned {sum(p['bytes'] for p in again['pruned']) / 1e6:.1f} MB; store "
          f"{store.disk_bytes(out) / 1e6:.1f} MB in {len(runs())} folders")
