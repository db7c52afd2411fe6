"""The nightly store without a solve: retention, a `current` that defends itself, --use, --status
and the notify command, on run folders built by hand (a result.json from tests.result_factory,
run.json and history lines as a night writes them)."""

from __future__ import annotations

import datetime as dt
import os
import shutil
from pathlib import Path
from typing import Any

import orjson
import pytest

from pixart_cli import io
from pixart_cli.errors import RuntimeFailure
from pixart_cli.models.nightly import CameraDrift, HistoryLine, NightlyConfig, Retention
from pixart_cli.models.result import Result
from pixart_cli.nightly import notify, retention, store
from tests.conftest import SAMPLES, run_cli
from tests.result_factory import make_result

DAY0 = dt.datetime(2026, 12, 1, 3, 15, tzinfo=dt.UTC)


@pytest.fixture(scope="module")
def results() -> dict[str, Result]:
    return {"accepted": make_result(("eucm",) * 4, n_presses=12, with_residuals=False),
            "rejected": make_result(("eucm",) * 4, n_presses=12, with_residuals=False,
                                    status="rejected")}


def _stamp(day: float) -> str:
    return (DAY0 + dt.timedelta(days=day)).strftime("%Y-%m-%dT%H%M%SZ")


def _run(out: Path, results: dict[str, Result], day: float, verdict: str = "accepted",
         raw_bytes: int = 5000, **extra: Any) -> Path:
    """A published run folder of ``day`` (run.json, result.json, raw.json of raw_bytes) and its
    history line; an accepted one also becomes current, as a night would do it."""
    folder = out / "runs" / _stamp(day)
    folder.mkdir(parents=True)
    io.write_model(folder / "result.json", results["accepted" if verdict == "accepted" else "rejected"])
    (folder / "raw.json").write_bytes(b"x" * raw_bytes)
    line = HistoryLine(schema_version="pixart.nightly-history/1",
                       date=(DAY0 + dt.timedelta(days=day)).isoformat(), verdict=verdict,
                       exit_code={"accepted": 0, "rejected": 4, "failed": 1}[verdict],
                       run_dir=f"runs/{folder.name}", rms_px=0.2, **extra)
    line.disk_bytes = store.disk_bytes(folder)
    io.write_model(folder / "run.json", line)
    store.append_history(out / store.HISTORY, line)
    if verdict == "accepted":
        store.switch_current(out, folder)
    return folder


def _store(tmp_path: Path, results: dict[str, Result]) -> dict[str, Path]:
    """Nights 0..8: accepted a0 a1 a2, rejected r3, accepted a4, rejected r5, failed f6, accepted a7,
    rejected r8 (current -> a7)."""
    out = tmp_path / "out"
    kinds = ["accepted", "accepted", "accepted", "rejected", "accepted", "rejected", "failed",
             "accepted", "rejected"]
    return {f"{k[0]}{d}": _run(out, results, d, k) for d, k in enumerate(kinds)}


def _names(items: list[Any]) -> set[tuple[str, str]]:
    return {(Path(i.run_dir).name, i.what) for i in items}


def test_retention_keeps_exactly_the_newest_n_and_m_and_raw_for_d_days(
        tmp_path: Path, results: dict[str, Result]) -> None:
    runs = _store(tmp_path, results)
    out = tmp_path / "out"
    now = DAY0 + dt.timedelta(days=9)
    rules = Retention(keep_accepted=2, keep_rejected=1, keep_raw_days=3.5)
    items = retention.plan(out, rules, now)
    st = {p: p.name for p in runs.values()}
    # accepted a0 a1 a2 a4 a7: keep a7 (current, last accepted) and a4; rejected / failed r3 r5 f6
    # r8: keep r8; raw older than 3.5 days among the kept: a4 (5 days); a7 (2 days) and r8 young
    assert _names(items) == {(st[runs[k]], "run") for k in ("a0", "a1", "a2", "r3", "r5", "f6")} | {
        (st[runs["a4"]], "raw")}
    assert all(i.bytes == store.disk_bytes(out / i.run_dir) for i in items if i.what == "run")
    assert [i.bytes for i in items if i.what == "raw"] == [5000]
    before = store.disk_bytes(out)
    done = retention.apply(out, items)
    assert done == items
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted(
        runs[k].name for k in ("a4", "a7", "r8"))
    assert not (runs["a4"] / "raw.json").exists() and (runs["a4"] / "result.json").is_file()
    assert (runs["a7"] / "raw.json").is_file() and (runs["r8"] / "raw.json").is_file()
    assert before - store.disk_bytes(out) == sum(i.bytes for i in items)
    assert store.current_state(out).run == runs["a7"].resolve()
    assert retention.plan(out, rules, now) == []          # idempotent: nothing more to do
    # null rules keep everything
    assert retention.plan(out, Retention(), now + dt.timedelta(days=999)) == []


def test_retention_never_touches_current_nor_the_last_accepted_run(
        tmp_path: Path, results: dict[str, Result]) -> None:
    runs = _store(tmp_path, results)
    out = tmp_path / "out"
    store.switch_current(out, runs["a1"])                 # rolled back by hand to an old run
    (out / "runs" / ".2026-12-20T031500Z.partial").mkdir()  # a run in progress
    foreign = out / "runs" / "notes"
    foreign.mkdir()                                        # no run.json: not ours to judge
    items = retention.plan(out, Retention(keep_accepted=1, keep_rejected=0, keep_raw_days=0),
                           DAY0 + dt.timedelta(days=30))
    gone = {n for n, w in _names(items) if w == "run"}
    assert runs["a1"].name not in gone and runs["a7"].name not in gone     # current, last accepted
    assert gone == {runs[k].name for k in ("a0", "a2", "r3", "a4", "r5", "f6", "r8")}
    assert {n for n, w in _names(items) if w == "raw"} == set()   # the two kept ones are protected
    retention.apply(out, items)
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted(
        [runs["a1"].name, runs["a7"].name, ".2026-12-20T031500Z.partial", "notes"])


def _cfg(tmp_path: Path, **over: Any) -> Path:
    shutil.copy(SAMPLES / "rig.json", tmp_path / "rig.json")
    (tmp_path / "logs").mkdir(exist_ok=True)
    io.write_json(tmp_path / "nightly.json", {"schema_version": "pixart.nightly/1", "rig": "rig.json",
                                              "source": {"log_dir": "logs"}, "output": "out", **over})
    return tmp_path / "nightly.json"


def test_prune_by_hand_dry_run_then_for_real(tmp_path: Path, results: dict[str, Result]) -> None:
    runs = _store(tmp_path, results)
    out = tmp_path / "out"
    cfg = _cfg(tmp_path, retention={"keep_accepted": 2, "keep_rejected": 1, "keep_raw_days": 3.5})
    now = ["--now", (DAY0 + dt.timedelta(days=9)).isoformat()]
    listing = sorted(p.name for p in (out / "runs").iterdir())
    n_lines = len(store.read_history(out / store.HISTORY))
    res = run_cli(["nightly", "--config", cfg, "--prune", "--dry-run", *now])
    assert f"would remove run runs/{runs['a0'].name} (keep_accepted 2" in res.output
    assert f"would remove raw runs/{runs['a4'].name} (keep_raw_days 3.5" in res.output
    assert sorted(p.name for p in (out / "runs").iterdir()) == listing     # nothing removed
    assert len(store.read_history(out / store.HISTORY)) == n_lines          # and no line
    doc = orjson.loads(run_cli(["nightly", "--config", cfg, "--prune", "--dry-run", "--json",
                                *now]).stdout)
    assert doc["dry_run"] and len(doc["pruned"]) == 7
    run_cli(["nightly", "--config", cfg, "--prune", *now])
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted(
        runs[k].name for k in ("a4", "a7", "r8"))
    last = store.read_history(out / store.HISTORY)[-1]
    own = len((out / store.HISTORY).read_bytes().splitlines()[-1]) + 1     # its own line came after
    assert last.event == "prune" and len(last.pruned) == 7
    # measured under the lock: its content (pid, host, time: ~100 bytes) was still there
    assert 0 <= last.disk_bytes - (store.disk_bytes(out) - own) < 300
    res = run_cli(["nightly", "--config", cfg, "--dry-run"], expect=2)
    assert "--dry-run goes with --prune" in res.output


def _hostile(out: Path, kind: str, results: dict[str, Result], tmp_path: Path) -> str:
    """Point current at something that must never be used; returns what it names."""
    link = out / "current"
    os.unlink(link)
    if kind == "outside":         # a complete accepted run, but not one of this store's
        foreign = tmp_path / "elsewhere" / "runs" / "2026-01-01T000000Z"
        shutil.copytree(out / "runs" / _stamp(7), foreign)
        target = os.path.relpath(foreign, out)
    elif kind == "dotdot":
        target = "runs/../../.."
    elif kind == "rejected":
        target = f"runs/{_stamp(8)}"
    elif kind == "broken_result":     # an accepted run whose result.json was damaged since
        (out / "runs" / _stamp(7) / "result.json").write_text("{not json")
        target = f"runs/{_stamp(7)}"
    elif kind == "dangling":
        target = "runs/2030-01-01T000000Z"
    else:
        raise AssertionError(kind)
    os.symlink(target, link)
    return target


@pytest.mark.parametrize("kind", ["outside", "dotdot", "rejected", "broken_result", "dangling"])
def test_a_current_that_is_not_an_accepted_run_of_the_store_is_never_used_and_is_repaired(
        tmp_path: Path, results: dict[str, Result], kind: str) -> None:
    runs = _store(tmp_path, results)
    out = tmp_path / "out"
    target = _hostile(out, kind, results, tmp_path)
    state = store.current_state(out)
    assert state.run is None and state.problem and state.text == target
    note = store.repair_current(out)
    # repaired to the last accepted run that validates (a4 when a7's result is the damaged one)
    good = runs["a4"] if kind == "broken_result" else runs["a7"]
    assert note is not None and repr(target) in note and note.endswith(f"repaired to runs/{good.name}")
    assert store.current_state(out).run == good.resolve()
    assert os.readlink(out / "current") == f"runs/{good.name}"
    assert (out / store.CURRENT_FILE).read_text().strip() == f"runs/{good.name}"
    assert store.repair_current(out) is None              # nothing left to repair


def test_a_night_repairs_current_and_says_so_in_history(tmp_path: Path,
                                                        results: dict[str, Result]) -> None:
    runs = _store(tmp_path, results)
    out = tmp_path / "out"
    target = _hostile(out, "outside", results, tmp_path)
    cfg = _cfg(tmp_path)
    res = run_cli(["nightly", "--config", cfg], expect=1)     # no log: fails, after the repair
    assert "no log matches" in res.output
    line = store.read_history(out / store.HISTORY)[-1]
    assert line.verdict == "failed" and line.repaired_current is not None
    assert repr(target) in line.repaired_current and runs["a7"].name in line.repaired_current
    assert store.current_state(out).run == runs["a7"].resolve()


def test_with_no_accepted_run_a_bad_current_is_removed_and_a_real_folder_refused(
        tmp_path: Path, results: dict[str, Result]) -> None:
    out = tmp_path / "out"
    r = _run(out, results, 0, "rejected")
    os.symlink(f"runs/{r.name}", out / "current")
    assert store.repair_current(out).endswith("removed (no accepted run to point at)")
    assert not (out / "current").is_symlink() and store.current_state(out).problem is None
    (out / "current").mkdir()                              # someone's folder: not ours to delete
    with pytest.raises(RuntimeFailure, match="current: not a symlink"):
        store.repair_current(out)


def test_pointer_file_is_used_where_there_are_no_symlinks(tmp_path: Path, results: dict[str, Result],
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    runs = _store(tmp_path, results)
    out = tmp_path / "out"

    def no_symlinks(*args: object, **kwargs: object) -> None:
        raise OSError(1, "Operation not permitted")     # what vfat / some SMB mounts answer

    monkeypatch.setattr(os, "symlink", no_symlinks)
    store.switch_current(out, runs["a4"])
    assert not (out / "current").exists() and not (out / "current").is_symlink()
    assert (out / store.CURRENT_FILE).read_text() == f"runs/{runs['a4'].name}\n"
    assert store.current_state(out).run == runs["a4"].resolve()
    (out / store.CURRENT_FILE).write_text("/etc\n")      # and it is checked like the link
    assert store.current_state(out).run is None
    assert store.repair_current(out).endswith(f"repaired to runs/{runs['a7'].name}")
    assert store.current_state(out).run == runs["a7"].resolve()


def test_use_points_current_at_an_accepted_run_by_hand(tmp_path: Path,
                                                       results: dict[str, Result]) -> None:
    runs = _store(tmp_path, results)
    out = tmp_path / "out"
    cfg = _cfg(tmp_path)
    run_cli(["nightly", "--config", cfg, "--use", runs["a2"].name])
    assert store.current_state(out).run == runs["a2"].resolve()
    line = store.read_history(out / store.HISTORY)[-1]
    assert line.event == "use" and line.run_dir == f"runs/{runs['a2'].name}"
    assert line.previous == f"runs/{runs['a7'].name}"
    run_cli(["nightly", "--config", cfg, "--use", f"runs/{runs['a7'].name}"])
    assert store.current_state(out).run == runs["a7"].resolve()
    for bad, why in ((runs["r8"].name, "the run was rejected, not accepted"),
                     ("2030-01-01T000000Z", "no run folder"),
                     (str(tmp_path), "is not a run folder of")):
        res = run_cli(["nightly", "--config", cfg, "--use", bad], expect=2)
        assert why in res.output
    assert store.current_state(out).run == runs["a7"].resolve()


def _status(cfg: Path, when: dt.datetime, expect: int, *extra: str) -> dict[str, Any]:
    res = run_cli(["nightly", "--config", cfg, "--status", "--json", "--now", when.isoformat(),
                   *extra], expect=expect)
    doc: dict[str, Any] = orjson.loads(res.stdout)
    return doc


def test_status_exit_codes(tmp_path: Path, results: dict[str, Result]) -> None:
    out = tmp_path / "out"
    cfg = _cfg(tmp_path, expect_every_h=26)
    doc = _status(cfg, DAY0, 4)                            # a new store: nothing ran yet
    assert not doc["healthy"] and "no nightly run yet" in doc["problems"]
    drift = [CameraDrift(camera="cam02", drift_mm=20.1, drift_deg=0.02, significance=11.8, moved=True,
                         sigma_mm=1.7, sigma_deg=0.03)]
    a0 = _run(out, results, 0)
    a1 = _run(out, results, 1, cameras=drift, moved=["cam02"], previous=f"runs/{a0.name}")
    doc = _status(cfg, DAY0 + dt.timedelta(days=1, hours=2), 0)
    assert doc["healthy"] and doc["problems"] == []
    cur = doc["current"]
    assert cur["run_dir"] == f"runs/{a1.name}" and cur["previous"] == f"runs/{a0.name}"
    assert cur["cameras"] == ["cam00", "cam01", "cam02", "cam03"]
    assert cur["rms_px"] == pytest.approx(results["accepted"].rms_px)
    assert cur["drift"][0]["camera"] == "cam02" and cur["drift"][0]["sigma_mm"] == 1.7
    assert [r["verdict"] for r in doc["runs"]] == ["accepted", "accepted"]
    assert doc["disk_bytes"] == store.disk_bytes(out) and doc["runs_disk_bytes"] > 10000
    assert doc["runs"][-1]["disk_bytes"] == store.disk_bytes(a1) - (a1 / "run.json").stat().st_size
    # overdue: the last run is more than expect_every_h old
    doc = _status(cfg, DAY0 + dt.timedelta(days=2, hours=3), 4)
    assert any(p.startswith("no run for 27.0 h (since ") and "expected every 26 h" in p for p in doc["problems"])
    # the last run rejected, then failed: unhealthy while current stays good
    for day, verdict in ((2, "rejected"), (3, "failed")):
        _run(out, results, day, verdict, reason=f"a {verdict} night")
        doc = _status(cfg, DAY0 + dt.timedelta(days=day, hours=1), 4)
        assert doc["problems"] == [f"last run {doc['last_run']['date']} {verdict}: a {verdict} night"]
        assert doc["current"]["run_dir"] == f"runs/{a1.name}"
    # the text form for people, -q prints it only when unhealthy
    text = run_cli(["nightly", "--config", cfg, "--status", "--now",
                    (DAY0 + dt.timedelta(days=3, hours=1)).isoformat()], expect=4).output
    assert "UNHEALTHY" in text and f"current: runs/{a1.name}" in text
    assert "cam02: 20.10 mm / 0.020 deg (11.8 sigma, sigma 1.70 mm) MOVED" in text
    _run(out, results, 4)
    assert run_cli(["-q", "nightly", "--config", cfg, "--status", "--now",
                    (DAY0 + dt.timedelta(days=4, hours=1)).isoformat()]).output == ""
    # a damaged current is unhealthy even after an accepted night
    os.unlink(out / "current")
    os.symlink("/", out / "current")
    doc = _status(cfg, DAY0 + dt.timedelta(days=4, hours=1), 4)
    assert doc["current"] is None and doc["problems"][0].startswith("current is not usable")


NOTIFY_CMD = ('n=$(ls notified/*.json 2>/dev/null | wc -l); cat > notified/$n.json; '
              'env | grep ^PIXART_NIGHTLY_ | sort > notified/$n.env')


def _notified(tmp_path: Path) -> list[tuple[dict[str, Any], dict[str, str]]]:
    folder = tmp_path / "notified"
    out = []
    for k in range(len(list(folder.glob("*.json")))):
        env = dict(x.split("=", 1) for x in (folder / f"{k}.env").read_text().splitlines())
        out.append((orjson.loads((folder / f"{k}.json").read_bytes()), env))
    return out


def test_notify_runs_the_command_with_the_summary_and_its_failure_changes_nothing(
        tmp_path: Path) -> None:
    (tmp_path / "notified").mkdir()
    cfg = _cfg(tmp_path, notify={"on": ["error", "stale"], "command": NOTIFY_CMD})
    run_cli(["nightly", "--config", cfg, "--now", "2026-12-02T03:15:00Z"], expect=1)   # no log
    ((doc, env),) = _notified(tmp_path)
    line = store.read_history(tmp_path / "out" / store.HISTORY)[-1]
    assert doc["event"] == "error" and doc["events"] == ["error"] and doc["verdict"] == "failed"
    assert doc["line"] == line.model_dump(mode="json") | {"notify": None}
    assert line.notify == "sent (error)"
    assert env["PIXART_NIGHTLY_EVENT"] == "error" and env["PIXART_NIGHTLY_VERDICT"] == "failed"
    assert env["PIXART_NIGHTLY_EXIT_CODE"] == "1" and "no log matches" in env["PIXART_NIGHTLY_REASON"]
    assert env["PIXART_NIGHTLY_DATE"] == "2026-12-02T03:15:00+00:00"
    assert env["PIXART_NIGHTLY_OUTPUT"] == str(tmp_path / "out")
    # a command that fails or hangs: logged, recorded, the night's verdict and exit code unchanged
    for command, why in (("echo 'webhook down' >&2; exit 3", "notify failed: exit 3: webhook down"),
                         ("sleep 30", "notify failed: timed out after 0.5 s")):
        cfg = _cfg(tmp_path, notify={"on": ["error"], "command": command, "timeout_s": 0.5})
        t0 = dt.datetime.now()
        res = run_cli(["nightly", "--config", cfg], expect=1)
        assert (dt.datetime.now() - t0).total_seconds() < 10
        assert "no log matches" in res.output
        line = store.read_history(tmp_path / "out" / store.HISTORY)[-1]
        assert line.verdict == "failed" and line.exit_code == 1 and line.notify == why
    # an event not in `on` sends nothing
    cfg = _cfg(tmp_path, notify={"on": ["rejected", "drift"], "command": NOTIFY_CMD})
    run_cli(["nightly", "--config", cfg], expect=1)
    assert len(_notified(tmp_path)) == 1
    assert store.read_history(tmp_path / "out" / store.HISTORY)[-1].notify is None


def test_notify_events_and_drift_text() -> None:
    base = {"schema_version": "pixart.nightly-history/1", "date": "2026-12-02T03:15:00+00:00"}
    moved = CameraDrift(camera="cam02", drift_mm=20.06, drift_deg=0.021, significance=11.79,
                        moved=True, sigma_mm=1.7, sigma_deg=0.031)
    lens = CameraDrift(camera="cam01", drift_mm=0.3, drift_deg=0.001, significance=0.4, moved=False,
                       intrinsics_changed=["fu", "fv"], intrinsics_significance=6.2)
    cases = [({"verdict": "failed", "exit_code": 1, "stale": True}, ["stale"]),
             ({"verdict": "failed", "exit_code": 1}, ["error"]),
             ({"verdict": "rejected", "exit_code": 4, "moved": ["cam02", "cam03"]}, ["rejected", "drift"]),
             ({"verdict": "accepted", "exit_code": 0, "intrinsics_changed": ["cam01"]}, ["drift"]),
             ({"verdict": "accepted", "exit_code": 0}, [])]
    for fields, events in cases:
        assert notify.events(HistoryLine.model_validate({**base, **fields})) == events
    line = HistoryLine.model_validate({**base, "verdict": "accepted", "exit_code": 0,
                                       "cameras": [moved.model_dump(), lens.model_dump()]})
    assert notify.drift_text(line) == [
        "camera cam02 moved 20.1 mm / 0.02 deg (11.8 sigma, sigma 1.7 mm / 0.031 deg)",
        "camera cam01 intrinsics changed: fu, fv (6.2 sigma)"]


def test_config_contract_names() -> None:
    cfg = NightlyConfig.model_validate({
        "schema_version": "pixart.nightly/1", "rig": "rig.json", "source": {"log_dir": "logs"},
        "output": "out", "expect_every_h": 30,
        "retention": {"keep_accepted": 30, "keep_rejected": 10, "keep_raw_days": 14},
        "notify": {"on": ["rejected", "drift", "error", "stale"], "command": "mail -s x lab"}})
    assert cfg.retention.keep_accepted == 30 and cfg.notify is not None
    with pytest.raises(ValueError):
        NightlyConfig.model_validate({**cfg.model_dump(), "notify": {"on": ["sunny"], "command": "x"}})
    samples = io.read_model(SAMPLES / "nightly.json", NightlyConfig)
    assert samples.retention.keep_accepted == 30 and samples.notify is not None
