"""Merge on hand-made blinks: LED indices from the schedule, rejections, sessions, summary."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from pixart_cli import io
from pixart_cli.errors import InvalidInput
from pixart_cli.filter import stage as filter_stage
from pixart_cli.merge import stage as merge
from pixart_cli.models.base import InputFile
from pixart_cli.models.blinks import BlinkRecord, Blinks, TimingOnly
from pixart_cli.models.rig import Rig
from tests.conftest import run_cli
from tests.synth_capture import Scene, write_capture

P = 0.2  # LED period of the sample rig (on 0.1 + off 0.1), s
LEAD = 0.2


@pytest.fixture
def rig(sample_rig_path: Path) -> Rig:
    return io.read_model(sample_rig_path, Rig)


def _blink(cam: int, t: float, u: float, v: float = 100.0) -> BlinkRecord:
    # blinks start up to one sample after the LED switches on
    return BlinkRecord(camera_id=cam, t_start_s=t + 0.004, t_end_s=t + 0.094, n_samples=10, u=u,
                       v=v, spread_px=0.5, stderr_px=0.16)


def _press(t_press: float, views: dict[int, list[int]]) -> list[BlinkRecord]:
    """Blinks of one press: per camera the LED indices it saw; u = 100 * camera + 10 * LED."""
    return [_blink(c, t_press + LEAD + k * P, 100.0 * c + 10.0 * k)
            for c, leds in views.items() for k in leds]


def _blinks(records: list[BlinkRecord], session: str = "s1",
            timing: list[TimingOnly] | None = None) -> Blinks:
    return Blinks(schema_version="pixart.blinks/1", session=session,
                  blinks=sorted(records, key=lambda b: b.t_start_s), timing_only=timing or [])


def _points_ok(obs) -> None:
    for k, pt in enumerate(obs.points):
        if pt is not None:
            assert pt[0] == 100.0 * obs.camera_id + 10.0 * k  # LED index k, not a count


def test_complete_and_partial_observations(rig: Rig) -> None:
    sets = merge.run([_blinks(_press(10.0, {0: [0, 1, 2, 3], 1: [1, 2, 3], 2: [0, 1, 3],
                                            3: [0, 2]}))], rig)
    obs = {o.camera_id: o for o in sets.observations}
    assert set(obs) == {0, 1, 2}  # camera 3 saw 2 of 4: dropped
    assert obs[0].complete and not obs[1].complete and not obs[2].complete
    assert obs[1].points[0] is None and obs[2].points[2] is None
    for o in obs.values():
        _points_ok(o)
    assert sets.summary["rejected_observations"] == {"too_few_leds": 1}
    assert sets.presses[0].t_start_s == pytest.approx(10.0 + LEAD, abs=0.01)


def test_camera_with_three_leds_alone_is_ambiguous_or_certain(rig: Rig) -> None:
    # LEDs 1-3 seen by nobody else: the first LED is uncertain (could be LEDs 2-4)
    amb = merge.run([_blinks(_press(10.0, {0: [0, 1, 2]}))], rig)
    assert amb.observations == [] and amb.rejected[0].reason.startswith("ambiguous_index")
    # LEDs 1, 2, 4: the gap fixes the indices
    sure = merge.run([_blinks(_press(10.0, {0: [0, 1, 3]}))], rig)
    assert len(sure.observations) == 1 and sure.observations[0].points[2] is None
    _points_ok(sure.observations[0])


def test_timing_only_tracks_fix_the_index(rig: Rig) -> None:
    # LED 1 was seen moving (rejected for drift) by camera 1: its timing still places the press
    timing = [TimingOnly(camera_id=1, t_start_s=10.0 + LEAD + 0.005, t_end_s=10.3, reason="drift")]
    sets = merge.run([_blinks(_press(10.0, {0: [1, 2, 3]}), timing=timing)], rig)
    assert len(sets.observations) == 1
    assert sets.observations[0].points[0] is None
    _points_ok(sets.observations[0])


def test_two_presses_close_together(rig: Rig) -> None:
    # the second press starts the moment the first one's sequence ends (lead + 4 periods)
    first = _press(10.0, {0: [0, 1, 2, 3], 1: [0, 1, 2, 3]})
    second = _press(10.0 + LEAD + 4 * P, {0: [0, 1, 2, 3], 1: [1, 2, 3]})
    sets = merge.run([_blinks(first + second)], rig)
    assert len(sets.presses) == 2 and len(sets.observations) == 4
    for o in sets.observations:
        _points_ok(o)
    assert sets.summary["pairs"]["cam00-cam01"] == 2


def test_duplicate_led_rejects_the_observation(rig: Rig) -> None:
    recs = _press(10.0, {0: [0, 1, 2, 3], 1: [0, 1, 2, 3]}) + [_blink(1, 10.0 + LEAD + P, 700.0)]
    sets = merge.run([_blinks(recs)], rig)
    assert [o.camera_id for o in sets.observations] == [0]
    assert sets.summary["rejected_observations"] == {"duplicate_led": 1}


def test_off_schedule_timing_is_rejected(rig: Rig) -> None:
    # blinks 0.3 s apart fit no 0.2 s period
    recs = [_blink(0, 10.0 + 0.3 * k, 10.0 * k) for k in range(4)]
    sets = merge.run([_blinks(recs)], rig)
    assert sets.observations == []
    assert any(r.reason.startswith("off_schedule") for r in sets.rejected)


def test_sessions_merge_and_keep_their_names(rig: Rig) -> None:
    a = _blinks(_press(10.0, {0: [0, 1, 2, 3], 1: [0, 1, 2, 3]}), session="monday")
    b = _blinks(_press(10.0, {0: [0, 1, 2, 3], 2: [0, 1, 2, 3]}) +
                _press(15.0, {2: [0, 1, 2, 3], 3: [0, 1, 2]}), session="tuesday")
    sets = merge.run([a, b], rig)
    assert [(p.press, p.session) for p in sets.presses] == [(0, "monday"), (1, "tuesday"),
                                                            (2, "tuesday")]
    s = sets.summary
    assert s["cameras"]["cam00"] == {"camera_id": 0, "complete": 2, "partial": 0}
    assert s["cameras"]["cam03"] == {"camera_id": 3, "complete": 0, "partial": 1}
    assert s["pairs"]["cam00-cam01"] == 1 and s["pairs"]["cam02-cam03"] == 1
    assert s["pairs"]["cam01-cam03"] == 0


def test_three_leds_in_one_camera_through_the_filter(tmp_path: Path, rig: Rig) -> None:
    # the seed's case end to end: camera 1 misses LED 2, camera 0 sees all four
    board = [(300.0, 300.0), (360.0, 300.0), (360.0, 330.0), (300.0, 330.0)]
    scene = Scene()
    scene.press(rig, 2.0, {0: board, 1: [(u + 100, v) for u, v in board[:1]] + [None] +
                           [(u + 100, v) for u, v in board[2:]]})
    path = tmp_path / "raw.json"
    write_capture(path, rig, scene, 4.0)
    sets = merge.run([filter_stage.run(str(path), rig)], rig)
    obs = {o.camera_id: o for o in sets.observations}
    assert obs[0].complete and not obs[1].complete and obs[1].points[1] is None
    for k in (0, 2, 3):
        assert obs[1].points[k] == pytest.approx([board[k][0] + 100, board[k][1]], abs=0.5)


def test_off_grid_timing_only_track_is_ignored(rig: Rig) -> None:
    # a drift track that starts 90 ms into LED 3 (a moving piece) cannot break a good press, and
    # two drift pieces of one moving LED 1 are not "two blinks on one LED"
    recs = _press(10.0, {0: [0, 1, 2, 3], 1: [1, 2, 3]})
    timing = [TimingOnly(camera_id=2, t_start_s=10.0 + LEAD + 2 * P + 0.09, t_end_s=10.75,
                         reason="drift"),
              TimingOnly(camera_id=1, t_start_s=10.0 + LEAD + 0.004, t_end_s=10.25, reason="drift"),
              TimingOnly(camera_id=1, t_start_s=10.0 + LEAD + 0.03, t_end_s=10.29, reason="drift")]
    sets = merge.run([_blinks(recs, timing=sorted(timing, key=lambda t: t.t_start_s))], rig)
    assert [o.camera_id for o in sets.observations] == [0, 1]
    assert sets.observations[1].points[0] is None
    for o in sets.observations:
        _points_ok(o)


def test_two_presses_back_to_back_through_the_filter(tmp_path: Path, rig: Rig) -> None:
    # same board pose pressed twice with no pause (second press when the first sequence ends),
    # and a killed capture (no trailer line): both presses, every LED at its own index
    board = [(300.0, 300.0), (360.0, 300.0), (360.0, 330.0), (300.0, 330.0)]
    scene = Scene()
    for t in (2.0, 2.0 + LEAD + 4 * P):
        scene.press(rig, t, {0: board, 1: [(u + 100, v + 50) for u, v in board]})
    path = tmp_path / "raw.json"
    write_capture(path, rig, scene, 5.0)
    lines = path.read_bytes().splitlines(keepends=True)
    path.write_bytes(b"".join(lines[:-1]))  # drop the trailer
    blinks = filter_stage.run(str(path), rig)
    assert blinks.capture_complete is False
    sets = merge.run([blinks], rig)
    assert len(sets.presses) == 2 and all(o.complete for o in sets.observations)
    assert len(sets.observations) == 4
    for o in sets.observations:
        shift = (0.0, 0.0) if o.camera_id == 0 else (100.0, 50.0)
        for k, pt in enumerate(o.points):
            assert pt == pytest.approx([board[k][0] + shift[0], board[k][1] + shift[1]], abs=0.5)


def _write(path: Path, blinks: Blinks) -> Path:
    io.write_model(path, blinks)
    return path


def _error_lines(res) -> list[str]:
    return [ln for ln in res.stderr.splitlines() if "error" in ln]


def test_the_same_file_twice_is_refused(tmp_path: Path, sample_rig_path: Path) -> None:
    one = _write(tmp_path / "blinks.json",
                 _blinks(_press(10.0, {0: [0, 1, 2, 3], 1: [0, 1, 2, 3]}), session="raw"))
    out = tmp_path / "sets.json"
    run_cli(["merge", one, "--rig", sample_rig_path, "-o", out])
    # once more through another path (./ prefix) and as a copy: same bytes, one capture
    (tmp_path / "copy.json").write_bytes(one.read_bytes())
    for second in (tmp_path / "." / "blinks.json", tmp_path / "copy.json"):
        res = run_cli(["merge", one, second, "--rig", sample_rig_path, "-o", tmp_path / "x.json"],
                      expect=3)
        (line,) = _error_lines(res)
        assert "blinks.json" in line and second.name in line and "twice" in line
    assert not (tmp_path / "x.json").exists()


def test_two_blinks_files_of_one_capture_are_refused(rig: Rig) -> None:
    # the same capture filtered twice under different session names: every press would count twice
    src = InputFile(path="raw.json", sha256="ab" * 32)
    a = _blinks(_press(10.0, {0: [0, 1, 2, 3]}), session="a").model_copy(update={"source": src})
    b = _blinks(_press(10.0, {0: [0, 1, 2, 3]}), session="b").model_copy(update={"source": src})
    with pytest.raises(InvalidInput, match="a.json and b.json: both are blinks of the same capture"):
        merge.run([a, b], rig, names=["a.json", "b.json"])


def test_equal_session_names_are_refused(tmp_path: Path, sample_rig_path: Path) -> None:
    # two different captures both called raw.* give session "raw"
    a = _write(tmp_path / "monday.json", _blinks(_press(10.0, {0: [0, 1, 2, 3]}), session="raw"))
    b = _write(tmp_path / "tuesday.json", _blinks(_press(20.0, {1: [0, 1, 2, 3]}), session="raw"))
    res = run_cli(["merge", a, b, "--rig", sample_rig_path, "-o", tmp_path / "sets.json"], expect=3)
    (line,) = _error_lines(res)
    assert "monday.json" in line and "tuesday.json" in line and "'raw'" in line
    assert "pixart filter --session NAME" in line
    # the advice works: the filter command has that option
    assert "--session" in run_cli(["filter", "--help"]).output


def test_cameras_missing_from_the_rig_warn_and_a_foreign_rig_fails(
        tmp_path: Path, sample_rig_path: Path) -> None:
    # a 16-camera capture merged against the 4-camera rig: cameras 4..15 are named once
    views = {c: [0, 1, 2, 3] for c in range(16)}
    path = _write(tmp_path / "b16.json", _blinks(_press(10.0, views)))
    res = run_cli(["merge", path, "--rig", sample_rig_path, "-o", tmp_path / "sets.json"])
    warnings = [ln for ln in res.stderr.splitlines() if "WARNING" in ln]
    assert len(warnings) == 1 and "camera id 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15" in warnings[0]
    # only cameras the rig lacks: exit 3, not a file with zero presses or an "unknown_camera" count
    foreign = _write(tmp_path / "b_other.json",
                     _blinks(_press(10.0, {c: [0, 1, 2, 3] for c in range(20, 24)})))
    res = run_cli(["merge", foreign, "--rig", sample_rig_path, "-o", tmp_path / "o.json"], expect=3)
    (line,) = _error_lines(res)
    assert "b_other.json" in line and "20, 21, 22, 23" in line and "wrong --rig" in line
    # the cameras all fit: no warning
    ok = _write(tmp_path / "b4.json", _blinks(_press(10.0, {c: [0, 1, 2, 3] for c in range(4)})))
    assert "WARNING" not in run_cli(["merge", ok, "--rig", sample_rig_path,
                                     "-o", tmp_path / "s4.json"]).stderr


@pytest.mark.parametrize("value", ["nan", "inf", "0", "-0.01"])
def test_tolerance_must_be_finite_and_positive(tmp_path: Path, sample_rig_path: Path,
                                               value: str) -> None:
    path = _write(tmp_path / "b.json", _blinks(_press(10.0, {0: [0, 1, 2, 3]})))
    res = run_cli(["merge", path, "--rig", sample_rig_path, "--tolerance-s", value,
                   "-o", tmp_path / "sets.json"], expect=2)
    assert "--tolerance-s" in res.stderr


def test_byte_identical_captures_under_other_names_only_warn(rig: Rig, caplog) -> None:
    # two captures with equal bytes but different names (a copy, or deterministic synthetic data):
    # merged, with a warning that their presses may count twice
    a = _blinks(_press(10.0, {0: [0, 1, 2, 3]}), session="monday").model_copy(
        update={"source": InputFile(path="monday.json", sha256="cd" * 32)})
    b = _blinks(_press(10.0, {0: [0, 1, 2, 3]}), session="tuesday").model_copy(
        update={"source": InputFile(path="tuesday.json", sha256="cd" * 32)})
    logger = logging.getLogger("pixart_cli")
    old = logger.propagate
    logger.propagate = True  # the CLI stops propagation; caplog listens at the root
    try:
        with caplog.at_level(logging.WARNING, logger="pixart_cli.merge.stage"):
            sets = merge.run([a, b], rig, names=["a.json", "b.json"])
    finally:
        logger.propagate = old
    assert len(sets.presses) == 2
    assert any("same bytes" in r.getMessage() and "a.json" in r.getMessage()
               for r in caplog.records)


def test_check_files_finds_one_file_under_two_names(tmp_path: Path) -> None:
    """merge.stage.check_files: a hard link (same inode, hash unknown), stdin twice and equal
    hashes are one file; distinct files and a missing one (left to the reader) pass."""
    import os

    a = _write(tmp_path / "a.json", _blinks(_press(10.0, {0: [0, 1, 2, 3]}), session="a"))
    b = _write(tmp_path / "b.json", _blinks(_press(10.0, {0: [0, 1, 2, 3]}), session="b"))
    os.link(a, tmp_path / "link.json")
    merge.check_files([str(a), str(b), str(tmp_path / "missing.json")], [None, None, None])
    with pytest.raises(InvalidInput, match=r"a\.json and .*link\.json: the same blinks file given "
                                           "twice"):
        merge.check_files([str(a), str(tmp_path / "link.json")], [None, None])
    with pytest.raises(InvalidInput, match="<stdin> and <stdin>"):
        merge.check_files(["-", "-"], [None, None])
    with pytest.raises(InvalidInput, match=r"missing\.json and .*b\.json"):
        merge.check_files([str(tmp_path / "missing.json"), str(b)], ["ab" * 32, "ab" * 32])
