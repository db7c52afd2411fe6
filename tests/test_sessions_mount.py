"""Sessions labelled floor / free when filtered, kept through merge, mixed by the job (issue 14)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from pixart_cli import io
from pixart_cli.filter.params import session_mount
from pixart_cli.formats.capture import CaptureStatus
from pixart_cli.job.stage import BOARD, board_sequences, build
from pixart_cli.models.capture import CaptureHeader
from pixart_cli.models.rig import Rig
from pixart_cli.models.sets import Observation, Press, Session, Sets
from tests.conftest import SAMPLES

RIG = io.read_model(SAMPLES / "rig.json", Rig)


def _sets(sessions: list[Session], per: int = 3) -> Sets:
    presses, obs = [], []
    for s in sessions:
        for _ in range(per):
            k = len(presses)
            presses.append(Press(press=k, session=s.name, t_start_s=float(k), cameras=[0, 1]))
            for cid in (0, 1):
                obs.append(Observation(press=k, camera_id=cid, points=[[100.0 + k, 200.0]] * 4,
                                       stderr_px=[0.05] * 4, complete=True))
    return Sets(schema_version="pixart.sets/1", presses=presses, observations=obs, sessions=sessions)


def test_mount_from_option_header_and_rig() -> None:
    st = CaptureStatus()
    assert session_mount(st, RIG, None, None, "x") == ("free", None)
    st.header = CaptureHeader(schema_version="pixart.capture/1", type="header", source={}, base_id=100,
                              tool_version="0", mount="floor", board_height_m=0.9)
    assert session_mount(st, RIG, None, None, "x") == ("floor", 0.9)
    assert session_mount(st, RIG, "floor", 0.3, "x") == ("floor", 0.3)
    assert session_mount(st, RIG, "free", None, "x") == ("free", None)
    rig = RIG.model_copy(deep=True)
    rig.board.height_m = 0.45
    assert session_mount(CaptureStatus(), rig, "floor", None, "x") == ("floor", 0.45)
    rig.board.height_m = None
    with pytest.raises(Exception, match="board height"):
        session_mount(CaptureStatus(), rig, "floor", None, "x")


def test_job_mixes_floor_and_free_sessions() -> None:
    sets = _sets([Session(name="robot", mount="floor", board_height_m=0.45),
                  Session(name="spacer", mount="floor", board_height_m=0.9),
                  Session(name="hand", mount="free")])
    seq_of, heights = board_sequences(RIG, sets)
    assert heights == {BOARD: None, f"{BOARD}_floor": 0.45, f"{BOARD}_floor_1": 0.9}
    assert [seq_of.get(p) for p in range(9)] == [f"{BOARD}_floor"] * 3 + [f"{BOARD}_floor_1"] * 3 + [None] * 3
    job, files = build(RIG, sets, data_name="job_data.json")
    seqs = {t["name"]: t.get("height_m") for t in job["transformations"] if not t["global"]}
    assert seqs == heights
    files = {k: v for k, v in files.items() if any(v)}   # (visgeom's export adds an empty extra file)
    assert set(files) == {"job_data.json", "job_data_floor.json", "job_data_floor_1.json"}
    # every press is in exactly one sequence's data file, at its own index
    for p in range(9):
        owners = [n for n, f in files.items() if f[p]]
        assert len(owners) == 1
    assert all(f[p] == [] for p in range(3, 9) for f in [files["job_data_floor.json"]])
    chains = {(b["camera"], b["transform_chain"][1]["name"]) for b in job["data"]}
    assert ("cam00", f"{BOARD}_floor_1") in chains and ("cam01", BOARD) in chains
    for seq in heights:   # every sequence has its observation blocks
        assert any(b["type"] == "ir_data" and b["transform_chain"][1]["name"] == seq for b in job["data"])
    # the sequence with most presses comes first (the solve places the cameras from it)
    more = _sets([Session(name="robot", mount="floor", board_height_m=0.45)], per=5)
    more = more.model_copy(update={"presses": more.presses + [Press(press=5, session="hand", t_start_s=5.0,
                                                                      cameras=[0])],
                                   "sessions": more.sessions + [Session(name="hand")]})
    assert list(board_sequences(RIG, more)[1]) == [f"{BOARD}_floor", BOARD]
    assert job["reference_frame"].startswith("floor frame") and "floor plane" in job["reference_frame"]


def test_sessions_without_mount_stay_one_free_sequence() -> None:
    job, files = build(RIG, _sets([Session(name="a")]))
    assert [t["name"] for t in job["transformations"] if not t["global"]] == [BOARD]
    assert [k for k, v in files.items() if any(v)] == ["job_data.json"]
    job, _ = build(RIG.model_copy(update={"board": RIG.board.model_copy(update={"height_m": 0.45})}),
                   _sets([Session(name="a")]), floor=True)
    assert [t.get("height_m") for t in job["transformations"] if not t["global"]] == [0.45]


def test_filter_merge_cli_carry_the_mount(tmp_path: Path, pixart) -> None:  # type: ignore[no-untyped-def]
    raw = tmp_path / "raw.json"
    pixart(["capture", "--rig", str(SAMPLES / "rig.json"), "--from-log", str(SAMPLES / "capture.log.gz"),
            "-o", str(raw)])
    rig = tmp_path / "rig.json"
    data = json.loads((SAMPLES / "rig.json").read_text())
    data["board"]["height_m"] = 0.45
    rig.write_text(json.dumps(data))
    pixart(["filter", str(raw), "--rig", str(rig), "--mount", "floor", "--session", "robot",
            "-o", str(tmp_path / "b.json")])
    b = json.loads((tmp_path / "b.json").read_text())
    assert (b["mount"], b["board_height_m"]) == ("floor", 0.45)
    pixart(["merge", str(tmp_path / "b.json"), "--rig", str(rig), "-o", str(tmp_path / "s.json")])
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["sessions"] == [{"name": "robot", "mount": "floor", "board_height_m": 0.45}]


def _hand_first(monkeypatch: pytest.MonkeyPatch) -> None:
    """The job's hand sequence before the floor one (as jobs were before the floor sequence came
    first): the solve then starts the cameras from the tilted hand presses."""
    from pixart_cli.job import stage as job_stage

    orig = job_stage.board_sequences

    def hand_first(rig: Rig, sets: Sets, floor: bool = False):  # type: ignore[no-untyped-def]
        seq_of, heights = orig(rig, sets, floor)
        return seq_of, dict(sorted(heights.items(), key=lambda kv: kv[0] != BOARD))

    monkeypatch.setattr(job_stage, "board_sequences", hand_first)


def _wrong_hand_poses(tmp: Path, res: Any) -> list[int]:
    """Hand presses whose solved board rotation is more than 5 deg from the truth's."""
    import numpy as np

    from pixart_cli.models.truth import Truth

    sets = io.read_model(tmp / "sets.json", Sets)
    truth = io.read_model(tmp / "night" / "hand" / "truth.json", Truth)
    solved = {b.press: np.asarray(b.T_ref_board) for b in res.board_poses}
    bad = []
    for p in sets.presses:
        if "hand" not in p.session or p.press not in solved:
            continue
        t = next(t for t in truth.presses if t.led_on_s and abs(t.led_on_s[0] - p.t_start_s) < 0.05)
        R = solved[p.press][:3, :3].T @ np.asarray(t.T_ref_board)[:3, :3]
        if np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))) > 5:
            bad.append(p.press)
    return bad


def _start_on_the_other_mirror(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every start of the solve with each hand press seen by one camera put on the other IPPE mirror
    of that view (at the start's camera pose): what the spanning tree used to do to some of them."""
    import numpy as np

    from pixart_cli import geometry
    from pixart_cli.solve import candidates, init
    from pixart_cli.solve import stage as solve_stage

    orig = init.starts

    def flipped(pj, values):  # type: ignore[no-untyped-def]
        out = []
        for label, poses, seq_T in orig(pj, values)[:]:
            seq_T = {n: dict(fr) for n, fr in seq_T.items()}
            views: dict[int, list[Any]] = {}
            for b in pj.blocks:
                if b.seq == BOARD:
                    for f in np.unique(b.frame):
                        views.setdefault(int(f), []).append(b)
            for f, bs in views.items():
                if len(bs) != 1 or f not in seq_T.get(BOARD, {}):
                    continue
                b = bs[0]
                rows = b.frame == f
                T_ref_cam = poses[b.chain[0][0]]
                S = seq_T[BOARD][f]
                for Tcb in candidates.pnp_candidates(pj.cams[b.camera].model, values[b.camera], b.X[rows], b.uv[rows]):
                    T = T_ref_cam @ Tcb
                    if np.linalg.norm(geometry.matrix_to_rotvec(T[:3, :3] @ S[:3, :3].T)) > 0.1:
                        seq_T[BOARD][f] = T
            out.append((label, poses, seq_T))
        return out

    monkeypatch.setattr(solve_stage, "starts", flipped)


@pytest.mark.slow
def test_tilted_presses_on_the_wrong_mirror_are_turned_over(tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """Simulated lab seed 13 (120 floor + 60 tilted hand presses, 41 of them seen by one camera)
    solved with the hand sequence first. Before issue 13 the start put 8 single-camera tilted presses
    on their wrong IPPE mirror (~30 deg off), LM kept them, their 32 points (5 % of cam00) were
    rejected and the outlier gate rejected the result; since the solve holds EUCM beta first (its
    cameras no longer wander along alpha-beta early on) it solves this night right by itself. The
    mirror check is tested by starting every single-camera hand press on its other mirror: LM keeps
    them, and after the solve the other mirror of every board with rejected points is scored at the
    solved cameras (solve/mirrors.py) and the solve restarted from it: no outlier, every hand press
    within 5 deg of the truth, result accepted. Without the check the same start is rejected."""
    from pixart_cli.solve import mirrors
    from pixart_cli.solve import stage as solve_stage
    from tests.test_floor_marks import lab_night

    sets_p, rig_p = lab_night(tmp_path, 13)
    _hand_first(monkeypatch)
    from pixart_cli.job.stage import build

    job, files = build(io.read_model(rig_p, Rig), io.read_model(sets_p, Sets), data_name="job_data.json")
    assert [t["name"] for t in job["transformations"] if not t["global"]][0] == BOARD
    for name, content in files.items():
        io.write_json(tmp_path / name, content)
    res = solve_stage.run(job, tmp_path)
    assert res.verdict.status == "accepted"
    assert sum(c.n_outliers for c in res.cameras) == 0
    assert _wrong_hand_poses(tmp_path, res) == []
    _start_on_the_other_mirror(monkeypatch)
    res = solve_stage.run(job, tmp_path)
    assert res.verdict.status == "accepted"
    assert sum(c.n_outliers for c in res.cameras) == 0
    assert _wrong_hand_poses(tmp_path, res) == []
    monkeypatch.setattr(mirrors, "better_mirrors", lambda *a: {})   # without the check: the failure
    res = solve_stage.run(job, tmp_path)
    assert res.verdict.status == "rejected" and len(_wrong_hand_poses(tmp_path, res)) >= 4
