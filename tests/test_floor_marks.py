"""Marked floor points fix the frame's x, y and yaw (issue 14 item 1): the rig's ``floor_marks`` /
``pixart job --mark``, the solve's gauge fix onto them (solve/marks.py), result.json's
``extra.frame`` (kind ``floor_marked``, its sigma) and localisation without any alignment.

The nights are the lab's recipe (tests/test_track_sim.py lab_calibration: simulate, capture, filter
``--mount floor`` / free, merge, job, solve; 120 flat presses at 0.45 m + 60 tilted, ceiling4). The
marks are two floor presses far apart, their coordinates the simulator's true board centres plus a
placement error drawn with the marks' sigma, so the solved frame must match the truth's frame in
x, y, yaw to within the reported sigma, with no alignment at all.

    python -m tests.test_floor_marks 3 11 12 13     # the table of docs/plan.md (both frames)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pixart_cli import geometry, io
from pixart_cli.models.result import Result
from pixart_cli.models.rig import FloorMark, Rig
from pixart_cli.models.sets import Sets
from pixart_cli.models.truth import Truth
from pixart_cli.solver import locsigma as ls
from tests.conftest import SAMPLES, run_cli

HEIGHTS = (0.15, 0.45, 0.9)
MARK_SIGMA_M = 0.001


# --- the night and its evaluation -------------------------------------------------------------

def lab_night(tmp: Path, seed: int, preset: str = "ceiling4", floor_presses: int = 120,
              hand_presses: int = 60) -> tuple[Path, Path]:
    """(sets.json, rig.json) of the lab's recipe, and the job and result without marks."""
    night = tmp / "night"
    for session, n, tilted in (("floor", floor_presses, "0"), ("hand", hand_presses, "1")):
        run_cli(["simulate", "--preset", preset, "--out", night / session, "--presses", str(n),
                 "--tilted-fraction", tilted, "--seed", str(seed)])
        run_cli(["capture", "--rig", night / "floor" / "rig.json", "--from-log", night / session / "capture.log",
                 "-o", tmp / f"raw_{session}.json"])
    rig = night / "floor" / "rig.json"
    run_cli(["filter", "--rig", rig, tmp / "raw_floor.json", "--mount", "floor", "-o", tmp / "b_floor.json"])
    run_cli(["filter", "--rig", rig, tmp / "raw_hand.json", "-o", tmp / "b_hand.json"])
    run_cli(["merge", "--rig", rig, tmp / "b_floor.json", tmp / "b_hand.json", "-o", tmp / "sets.json"])
    return tmp / "sets.json", rig


def solve_night(tmp: Path, sets: Path, rig: Path, name: str, extra: list[str] | None = None) -> Result:
    run_cli(["job", "--rig", rig, sets, "-o", tmp / f"{name}.json", *(extra or [])])
    run_cli(["solve", tmp / f"{name}.json", "-o", tmp / f"{name}_result.json"])
    return io.read_model(tmp / f"{name}_result.json", Result)


def true_centres(tmp: Path, sets: Sets, rig: Rig) -> dict[int, np.ndarray]:
    """Press index of the sets -> true board centre (3,) of the floor session (matched by time)."""
    truth = io.read_model(tmp / "night" / "floor" / "truth.json", Truth)
    centre = np.mean(np.asarray(rig.board.points_m), axis=0)
    out = {}
    for p in sets.presses:
        if "floor" not in p.session:
            continue
        for t in truth.presses:
            if t.led_on_s and abs(t.led_on_s[0] - p.t_start_s) < 0.05:
                T = np.asarray(t.T_ref_board)
                out[p.press] = T[:3, :3] @ centre + T[:3, 3]
    return out


def pick_marks(sets: Sets, centres: dict[int, np.ndarray], rng: np.random.Generator,
               sigma_m: float = MARK_SIGMA_M) -> list[FloorMark]:
    """Two floor presses seen by two or more cameras, farthest apart; marks at their true centres
    plus a placement error of ``sigma_m``."""
    seen = {p.press for p in sets.presses if len(p.cameras) >= 2 and p.press in centres}
    ks = sorted(seen)
    best = max(((a, b) for i, a in enumerate(ks) for b in ks[i + 1:]),
               key=lambda ab: float(np.linalg.norm(centres[ab[0]][:2] - centres[ab[1]][:2])))
    return [FloorMark(press=k, x_m=float(centres[k][0] + rng.normal(0, sigma_m)),
                      y_m=float(centres[k][1] + rng.normal(0, sigma_m)), sigma_m=sigma_m) for k in best]


def loc_cameras(res: Result) -> tuple[list[ls.LocCamera], np.ndarray, dict[str, Any]]:
    loc = res.extra["localisation"]
    by = {c.name: c for c in res.cameras}
    cams = [ls.LocCamera(e["name"], by[e["name"]].model, np.asarray(by[e["name"]].values),
                         np.asarray(by[e["name"]].T_ref_cam), by[e["name"]].image_width or 1024,
                         by[e["name"]].image_height or 768) for e in loc["cameras"]]
    return cams, np.asarray(loc["covariance"]), loc


def localisation_errors(res: Result, truth: Truth, h: float, align: bool) -> tuple[np.ndarray, np.ndarray]:
    """(errors mm, predicted sigma mm) of true LED projections at height h over the floor, localised
    by each camera of ``res``: after the best pooled x, y, yaw alignment (``align``) or as they are
    (a frame fixed by marks). The prediction is result.json's, aligned the same way."""
    est, C, _ = loc_cameras(res)
    tru = {t.name: t for t in truth.cameras}
    hm = ls.height_map(est, C, h, 0.05, 0.0, pairs=False, align=align)
    hits, ref, sig = [], [], []
    for i, e in enumerate(est):
        t = tru[e.name]
        uv, ok = ls.project(ls.LocCamera(t.name, t.model, np.asarray(t.values), np.asarray(t.T_ref_cam),
                                         e.width, e.height), hm.grid)
        ok &= np.isfinite(hm.single[i])
        hits.append(ls._plane(*ls.rays(e.model, e.values, e.T, uv[ok]), h))
        ref.append(hm.grid[ok, :2])
        sig.append(hm.single[i, ok])
    H, R, S = np.concatenate(hits), np.concatenate(ref), np.concatenate(sig)
    if align:
        ca, cb = H.mean(0), R.mean(0)
        A, B = H - ca, R - cb
        th = np.arctan2(np.sum(A[:, 0] * B[:, 1] - A[:, 1] * B[:, 0]), np.sum(A * B))
        Rm = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        H = A @ Rm.T + cb
    return 1000 * np.linalg.norm(H - R, axis=1), S


def frame_error(res: Result, truth: Truth) -> np.ndarray:
    """(tx mm, ty mm, rz mrad): the best-fit x, y, yaw motion from the solved cameras to the true
    ones, in the metric and about the centroid that extra.frame's sigma uses (solver/locsigma.py)."""
    est, _, _ = loc_cameras(res)
    tru = {t.name: t for t in truth.cameras}
    Te = np.array([c.T for c in est])
    Tt = np.array([np.asarray(tru[c.name].T_ref_cam) for c in est])
    q = Te[:, :3, 3] - Te[:, :3, 3].mean(0)
    ell = max(float(np.sqrt(np.mean(np.sum(q ** 2, axis=1)))), 0.01)
    # small-motion fit: [dt, dr] per camera (truth - solved) onto x, y, yaw about the centroid
    rows, rhs, w = [], [], []
    for a, b, qi in zip(Te, Tt, q, strict=True):
        dt = b[:3, 3] - a[:3, 3]
        dr = geometry.matrix_to_rotvec(b[:3, :3] @ a[:3, :3].T)
        rows += [[1, 0, -qi[1]], [0, 1, qi[0]], [0, 0, 1]]
        rhs += [dt[0], dt[1], dr[2]]
        w += [1.0, 1.0, ell * ell]
    Am, bv, wv = np.array(rows, float), np.array(rhs), np.array(w)
    x = np.linalg.lstsq(Am * np.sqrt(wv)[:, None], bv * np.sqrt(wv), rcond=None)[0]
    return 1000 * x


def heldout_localisation(tmp: Path, seed: int, result: Path, n_calib: int = 120, n_more: int = 40,
                         preset: str = "ceiling4") -> tuple[np.ndarray, np.ndarray]:
    """(horizontal errors mm, sigma_mm) of the single-camera LEDs (averaged blinks, ``pixart
    filter``) of ``n_more`` held-out flat presses at 0.45 m localised by ``pixart localize --calib
    result`` (points.json, no alignment of any kind), against the simulator's truth: the same seed with more presses gives the same
    cameras and the calibration night's presses first, then new ones."""
    from pixart_cli.localize.sigma import add_sigmas
    from pixart_cli.models.points import LocalizedPoint, Points

    out = tmp / "heldout"
    run_cli(["simulate", "--preset", preset, "--out", out, "--presses", str(n_calib + n_more),
             "--tilted-fraction", "0", "--seed", str(seed)])
    run_cli(["capture", "--rig", out / "rig.json", "--from-log", out / "capture.log", "-o", out / "raw.json"])
    run_cli(["filter", "--rig", out / "rig.json", out / "raw.json", "--mount", "floor", "-o", out / "blinks.json"])
    run_cli(["localize", out / "blinks.json", "--calib", result, "--height-m", "0.45", "-o", out / "points.json"])
    truth = io.read_model(out / "truth.json", Truth)
    board = np.asarray(io.read_model(out / "rig.json", Rig).board.points_m)
    starts = np.array([p.t_press_s for p in truth.presses])
    err, sig = [], []
    pts = io.read_model(out / "points.json", Points).points
    # an LED seen by several cameras also has each camera's plane hit (plane_xyz_m): the same
    # single-camera localisation, given its sigma_mm as localize gives a lone camera's
    single = [LocalizedPoint(t_s=p.t_s, xyz_m=xyz, cameras=[cam], method="plane")
              for p in pts for cam, xyz in (p.plane_xyz_m or {}).items()]
    add_sigmas(single, io.read_model(result, Result), 0.45)
    for p in [q for q in pts if q.method == "plane"] + single:
        k = int(np.searchsorted(starts, p.t_s, side="right")) - 1
        if p.method != "plane" or k < n_calib or p.sigma_mm is None or truth.presses[k].moving_start:
            continue
        T = np.asarray(truth.presses[k].T_ref_board)
        leds = board @ T[:3, :3].T + T[:3, 3]
        d = 1000 * np.linalg.norm(leds[:, :2] - np.asarray(p.xyz_m[:2]), axis=1)
        if d.min() < 50.0:   # the LED of that press (they are 120 mm apart); a glitch otherwise
            err.append(float(d.min()))
            sig.append(p.sigma_mm)
    return np.asarray(err), np.asarray(sig)


def floor_frame_error(res: Result, truth: Truth, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(x mm, y mm, yaw mrad) of the best x, y, yaw fit of the localised floor at height h onto the
    truth (about the seen floor's centre; the motion the floor evaluation aligns away), and its
    predicted sigma from result.json's covariance (the same fit applied to the calibration error)."""
    est, C, _ = loc_cameras(res)
    tru = {t.name: t for t in truth.cameras}
    grid = ls.floor_grid(est, h, 0.05)
    parts, M, centre = ls.aligned_jacobians(est, grid, h)
    rows, rhs = [], []
    for (ok, _, _), e in zip(parts, est, strict=True):
        t = tru[e.name]
        uv, ok2 = ls.project(ls.LocCamera(t.name, t.model, np.asarray(t.values), np.asarray(t.T_ref_cam),
                                          e.width, e.height), grid)
        sel = ok & ok2
        hit = ls._plane(*ls.rays(e.model, e.values, e.T, uv[sel]), h)
        rows.append(ls._rigid2(grid[sel, :2], centre).reshape(-1, 3))
        rhs.append((grid[sel, :2] - hit).ravel())
    x = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    return 1000 * x, 1000 * np.sqrt(np.diag(M @ C @ M.T))


def night_figures(tmp: Path, seed: int, rng_seed: int | None = None) -> dict[str, Any]:
    """One night solved without and with two marks: frame errors and sigmas, localisation errors
    against sigma per height (aligned for the floor frame, not aligned for the marked one)."""
    sets_p, rig_p = lab_night(tmp, seed)
    sets, rig = io.read_model(sets_p, Sets), io.read_model(rig_p, Rig)
    truth = io.read_model(tmp / "night" / "floor" / "truth.json", Truth)
    rng = np.random.default_rng([seed, 0x3A4B] if rng_seed is None else rng_seed)
    marks = pick_marks(sets, true_centres(tmp, sets, rig), rng)
    out: dict[str, Any] = {"seed": seed, "marks": [m.model_dump() for m in marks]}
    for name, extra, align in (("floor", [], True),
                               ("marked", [a for m in marks for a in ("--mark", f"{m.press}:{m.x_m},{m.y_m},{m.sigma_m}")],
                                False)):
        res = solve_night(tmp, sets_p, rig_p, name, extra)
        fr = res.extra["frame"]
        row: dict[str, Any] = {"status": res.verdict.status, "frame": fr,
                               "frame_error": frame_error(res, truth).tolist(),
                               "outliers": {c.name: c.n_outliers for c in res.cameras}, "heights": {},
                               "floor_frame": [v.tolist() for v in floor_frame_error(res, truth, 0.45)]}
        for h in HEIGHTS:
            e, s = localisation_errors(res, truth, h, align)
            row["heights"][h] = {"err": e, "sig": s}
        out[name] = row
    return out


# --- tests ------------------------------------------------------------------------------------

def _rig_with_marks(marks: list[dict[str, Any]]) -> dict[str, Any]:
    data = json.loads((SAMPLES / "rig.json").read_text())
    data["floor_marks"] = marks
    return data


def test_rig_floor_marks_contract() -> None:
    rig = Rig.model_validate(_rig_with_marks([{"press": 3, "x_m": 0.0, "y_m": 0.0},
                                               {"t_s": 1765000800.5, "x_m": 1.0, "y_m": 0.0, "sigma_m": 0.003}]))
    assert rig.floor_marks is not None and rig.floor_marks[0].sigma_m == 0.002
    assert "floor_marks" in rig.model_dump(mode="json", by_alias=True)
    plain = Rig.model_validate(json.loads((SAMPLES / "rig.json").read_text()))
    assert "floor_marks" not in plain.model_dump(mode="json", by_alias=True)   # files stay as they were
    for bad, msg in (([{"press": 1, "x_m": 0, "y_m": 0}], "at least two"),
                     ([{"press": 1, "x_m": 0, "y_m": 0}, {"press": 1, "x_m": 1, "y_m": 0}], "twice"),
                     ([{"press": 1, "x_m": 0, "y_m": 0}, {"press": 2, "x_m": 0.01, "y_m": 0}], "apart"),
                     ([{"x_m": 0, "y_m": 0}, {"press": 2, "x_m": 1, "y_m": 0}], "one of them"),
                     ([{"press": 1, "t_s": 5.0, "x_m": 0, "y_m": 0}, {"press": 2, "x_m": 1, "y_m": 0}], "one of them")):
        with pytest.raises(ValueError, match=msg):
            Rig.model_validate(_rig_with_marks(bad))


def test_mark_option_parsing() -> None:
    from pixart_cli.errors import UsageError
    from pixart_cli.job.marks import parse_cli

    a, b = parse_cli(["12:0,0", "t=1765000800.5:1.5,-0.25,0.004"])
    assert (a.press, a.x_m, a.y_m, a.sigma_m) == (12, 0.0, 0.0, 0.002)
    assert (b.t_s, b.x_m, b.y_m, b.sigma_m) == (1765000800.5, 1.5, -0.25, 0.004)
    for bad in (["12:0"], ["x:0,0", "1:1,0"], ["12;0,0", "1:1,0"], ["1:0,0,-1", "2:1,0"], ["1:0,0"],
                ["1:0,0", "2:0,0"]):
        with pytest.raises(UsageError):
            parse_cli(bad)


def test_job_writes_marks_and_names_bad_presses(tmp_path: Path, pixart) -> None:  # type: ignore[no-untyped-def]
    sets = SAMPLES / "out" / "sets.json"
    rig = SAMPLES / "rig.json"
    s = io.read_model(sets, Sets)
    k0, k1 = s.presses[1].press, s.presses[-1].press
    pixart(["job", "--rig", str(rig), str(sets), "-o", str(tmp_path / "job.json"), "--floor",
            "--mark", f"{k0}:0,0", "--mark", f"t={s.presses[-1].t_start_s + 0.3}:1,0"])
    job = json.loads((tmp_path / "job.json").read_text())
    fm = job["floor_marks"]
    assert [m["index"] for m in fm] == [k0, k1] and fm[1]["x_m"] == 1.0
    assert fm[0]["point_m"] == pytest.approx(np.mean(io.read_model(rig, Rig).board.points_m, axis=0).tolist())
    assert "marked floor points" in job["reference_frame"]
    r = pixart(["job", "--rig", str(rig), str(sets), "-o", str(tmp_path / "j2.json"), "--floor",
                "--mark", f"{k0}:0,0", "--mark", "99999:1,0"], expect=3)
    assert "press 99999 is not in the sets" in r.stderr and "Traceback" not in r.stderr
    r = pixart(["job", "--rig", str(rig), str(sets), "-o", str(tmp_path / "j3.json"), "--floor",
                "--mark", f"{k0}:0,0", "--mark", "t=1.0:1,0"], expect=3)
    assert "no press starts within" in r.stderr
    r = pixart(["job", "--rig", str(rig), str(sets), "-o", str(tmp_path / "j4.json"), "--mark", "1:0,0"],
               expect=2)
    assert "at least two" in r.stderr
    assert not (tmp_path / "j2.json").exists() and not (tmp_path / "j3.json").exists()


def test_job_refuses_marks_without_a_floor_plane(tmp_path: Path, pixart) -> None:  # type: ignore[no-untyped-def]
    """Marks fix x, y and yaw of a floor frame: on a job whose board poses are all free (no --floor,
    no floor session) the solve's frame gate would reject every result, so job stops first, with
    one line naming the fix; the rig's floor_marks likewise."""
    sets = SAMPLES / "out" / "sets.json"
    s = io.read_model(sets, Sets)
    k0, k1 = s.presses[1].press, s.presses[-1].press
    r = pixart(["job", "--rig", str(SAMPLES / "rig.json"), str(sets), "-o", str(tmp_path / "j.json"),
                "--mark", f"{k0}:0,0", "--mark", f"{k1}:1,0"], expect=3)
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "--mark" in err[0] and "--floor" in err[0] and "--mount floor" in err[0]
    assert not (tmp_path / "j.json").exists()
    rig = tmp_path / "rig.json"
    rig.write_text(json.dumps(_rig_with_marks([{"press": k0, "x_m": 0.0, "y_m": 0.0},
                                               {"press": k1, "x_m": 1.0, "y_m": 0.0}])))
    r = pixart(["job", "--rig", str(rig), str(sets), "-o", str(tmp_path / "j.json")], expect=3)
    assert "rig: floor_marks" in r.stderr and "--floor" in r.stderr and "Traceback" not in r.stderr
    # with the floor plane the same marks make a job the solve's frame gate accepts the frame of
    pixart(["job", "--rig", str(rig), str(sets), "-o", str(tmp_path / "j.json"), "--floor"])
    job = json.loads((tmp_path / "j.json").read_text())
    assert "floor" in job["reference_frame"] and len(job["floor_marks"]) == 2


def test_job_refuses_a_marked_press_without_a_complete_view(tmp_path: Path, pixart) -> None:  # type: ignore[no-untyped-def]
    """A press seen only partly (3 of the 4 LEDs) by one camera is one the solve cannot place
    (PnP needs a whole view, P3P partial views in two cameras): job names it and why (exit 3),
    instead of a job whose solve drops the mark with a warning."""
    sets = SAMPLES / "out" / "sets.json"
    s = io.read_model(sets, Sets)
    n = len(io.read_model(SAMPLES / "rig.json", Rig).board.points_m)
    views: dict[int, list[int]] = {}
    for o in s.observations:
        views.setdefault(o.press, []).append(sum(p is not None for p in o.points))
    partial = [k for k, v in views.items() if max(v) < n and len(v) == 1]
    whole = [k for k, v in views.items() if max(v) == n]
    assert partial and len(whole) >= 2
    r = pixart(["job", "--rig", str(SAMPLES / "rig.json"), str(sets), "-o", str(tmp_path / "j.json"),
                "--floor", "--mark", f"{whole[0]}:0,0", "--mark", f"{partial[0]}:1,0"], expect=3)
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in r.stderr, r.stderr
    assert f"--mark[1]: press {partial[0]} has no complete view" in err[0]
    assert not (tmp_path / "j.json").exists()


def test_marks_move_the_frame_onto_them_and_keep_the_rig(tmp_path: Path) -> None:
    """The sample job (a pose-priors frame) with two marks at the solved board centres of two
    presses moved by a known x, y, yaw H: the solve moves every pose by exactly H (the marks are
    consistent: no misfit), the rig's shape and its relative covariance are untouched, result.json
    says ``marked``, the frame's yaw sigma shrinks from the guesses' ~60 mrad to the marks' and
    boards' own, roll, pitch and z stay the guesses', and localisation sigma is not aligned."""
    from pixart_cli.localize.sigma import add_sigmas
    from pixart_cli.models.points import LocalizedPoint
    from pixart_cli.solve import stage as solve

    out = SAMPLES / "out"
    base = io.read_model(out / "result.json", Result)
    rig = io.read_model(SAMPLES / "rig.json", Rig)
    centre = np.mean(np.asarray(rig.board.points_m), axis=0)
    cen = {b.press: (np.asarray(b.T_ref_board) @ np.r_[centre, 1.0])[:3] for b in base.board_poses}
    ks = sorted(cen)
    # two presses far apart at one height (marks at different heights leave yaw tied to the
    # guesses' roll and pitch when no floor session fixes them)
    a, b = max(((p, q) for i, p in enumerate(ks) for q in ks[i + 1:] if abs(cen[p][2] - cen[q][2]) < 0.03),
               key=lambda pq: float(np.linalg.norm(cen[pq[0]][:2] - cen[pq[1]][:2])))
    H = np.eye(4)
    H[:3, :3] = geometry.rot_z(0.02)
    H[:2, 3] = [0.1, -0.05]
    job = json.loads((out / "job.json").read_text())
    job["floor_marks"] = [{"sequence": "T_ref_board", "index": k, "point_m": centre.tolist(),
                           "x_m": float((H @ np.r_[cen[k], 1.0])[0]), "y_m": float((H @ np.r_[cen[k], 1.0])[1]),
                           "sigma_m": 0.0005} for k in (a, b)]
    res = solve.run(job, out)
    fr = res.extra["frame"]
    assert fr["kind"] == "marked" and fr["fixed_by_marks"] == ["x", "y", "yaw"]
    assert fr["moved"]["yaw_rad"] == pytest.approx(0.02, abs=2e-4)
    assert [m["residual_mm"] for m in fr["marks"]] == pytest.approx([0.0, 0.0], abs=0.05)
    for c0, c1 in zip(base.cameras, res.cameras, strict=True):
        T0, T1 = np.asarray(c0.T_ref_cam), np.asarray(c1.T_ref_cam)
        assert np.allclose(T1[:3, 3], (H @ T0)[:3, 3], atol=2e-4)     # 0.2 mm (re-solve tolerance)
        assert np.allclose(T1[:3, :3], (H @ T0)[:3, :3], atol=2e-4)
        assert np.allclose(c1.relative_position_sigma_m, c0.relative_position_sigma_m, rtol=0.02)
    s0, s1 = base.extra["frame"]["sigma"], fr["sigma"]
    assert s0["rz"] > 40 and s1["rz"] < 0.1 * s0["rz"]
    # without a floor session roll and pitch stay the guesses' (~70 mrad): tilting the rig about the
    # marks moves the cameras' centroid (~2.5 m up) sideways, so its x, y are less pinned than by the
    # guesses' own 0.1 m positions, which no longer count; z stays the guesses'
    assert s1["rx"] == pytest.approx(s0["rx"], rel=0.05) and s1["tz"] == pytest.approx(s0["tz"], rel=0.05)
    assert res.extra["localisation"]["removed"] == []
    cam = res.cameras[0]
    X = (np.asarray(cam.T_ref_cam) @ np.r_[0.0, 0.0, 2.0, 1.0])[:3]
    pts = [LocalizedPoint(t_s=0.0, xyz_m=[float(X[0]), float(X[1]), 0.45], method="plane", cameras=[cam.name])]
    add_sigmas(pts, res, 0.45)
    aligned = res.model_copy(deep=True)
    aligned.extra["localisation"]["removed"] = ["tx", "ty", "rz"]
    pa = [p.model_copy() for p in pts]
    add_sigmas(pa, aligned, 0.45)
    assert pts[0].sigma_mm is not None and pa[0].sigma_mm is not None
    assert pts[0].sigma_mm > pa[0].sigma_mm   # the frame's own uncertainty is in it
    # a mark 0.1 m off (a wrong press, a mis-measured point): both sit ~50 mm off, named in warnings
    job["floor_marks"][1]["x_m"] += 0.1
    bad = solve.run(job, out)
    assert [m["residual_mm"] > 40 for m in bad.extra["frame"]["marks"]] == [True, True]
    assert sum(w.code == "floor_mark_misfit" for w in bad.warnings) == 2


def test_rig_marks_go_into_the_job_and_mark_replaces_them(tmp_path: Path, pixart) -> None:  # type: ignore[no-untyped-def]
    sets = SAMPLES / "out" / "sets.json"
    s = io.read_model(sets, Sets)
    k0, k1 = s.presses[1].press, s.presses[-2].press
    rig = tmp_path / "rig.json"
    rig.write_text(json.dumps(_rig_with_marks([{"press": k0, "x_m": 0.0, "y_m": 0.0},
                                               {"press": k1, "x_m": 1.0, "y_m": 0.5, "sigma_m": 0.004}])))
    pixart(["job", "--rig", str(rig), str(sets), "-o", str(tmp_path / "job.json"), "--floor"])
    fm = json.loads((tmp_path / "job.json").read_text())["floor_marks"]
    assert [(m["index"], m["x_m"], m["y_m"], m["sigma_m"]) for m in fm] == [(k0, 0.0, 0.0, 0.002), (k1, 1.0, 0.5, 0.004)]
    pixart(["job", "--rig", str(rig), str(sets), "-o", str(tmp_path / "j2.json"), "--floor", "--mark", f"{k1}:2,0",
            "--mark", f"{k0}:0,2"])
    fm = json.loads((tmp_path / "j2.json").read_text())["floor_marks"]
    assert [(m["index"], m["x_m"], m["y_m"]) for m in fm] == [(k1, 2.0, 0.0), (k0, 0.0, 2.0)]
    pixart(["job", "--rig", str(SAMPLES / "rig.json"), str(sets), "-o", str(tmp_path / "j3.json")])
    assert "floor_marks" not in json.loads((tmp_path / "j3.json").read_text())


def _z(fig: dict[str, Any]) -> np.ndarray:
    fr = fig["marked"]["frame"]
    sig = np.array([fr["sigma"]["tx"], fr["sigma"]["ty"], fr["sigma"]["rz"]])
    return np.asarray(fig["marked"]["frame_error"]) / sig


@pytest.mark.slow
def test_marked_frame_matches_the_truth_within_its_sigma(tmp_path: Path) -> None:
    """Two nights, each solved with two marks (1 mm placement error drawn): result.json says
    ``floor_marked`` and its frame sigma shrinks from the pose priors' ~50 mm to a few mm; the
    floor localised at the board height sits on the truth's within its predicted sigma in x, y and
    yaw (no alignment); the camera poses as a whole too (within 4 sigma: camera positions carry the
    focal / height trade-off, which the prediction underrates by up to 1.7x at other heights,
    docs/plan.md); localisation errors without alignment are honest against result.json's sigma
    (RMS error/sigma within 0.5-1.6 per night at the board height: one night is one correlated
    draw of the frame); so are the held-out LEDs that ``pixart localize`` places with that
    calibration against their ``sigma_mm`` (40 more flat presses, pooled RMS within 0.5-1.6)."""
    figs = [night_figures(tmp_path / f"s{s}", s) for s in (3, 12)]
    zf, zc = [], []
    for f in figs:
        fl, mk = f["floor"], f["marked"]
        fr = mk["frame"]
        assert fr["kind"] == "floor_marked" and fr["fixed_by_marks"] == ["x", "y", "yaw"]
        assert mk["status"] == "accepted" and len(fr["marks"]) == 2
        assert fl["frame"]["kind"] == "floor" and fl["frame"]["sigma"]["tx"] > 40
        assert fr["sigma"]["tx"] < 0.15 * fl["frame"]["sigma"]["tx"] and fr["sigma"]["rz"] < 3.0
        err, sig = (np.asarray(v) for v in mk["floor_frame"])
        zf.append(err / sig)
        zc.append(_z(f))
        e, s = mk["heights"][0.45]["err"], mk["heights"][0.45]["sig"]
        rms = float(np.sqrt(np.mean((e / s) ** 2)))
        print(f"seed {f['seed']}: floor frame at 0.45 m z {np.round(zf[-1], 2)}, cameras' frame z "
              f"{np.round(zc[-1], 2)}, RMS localisation error/sigma (no alignment) {rms:.2f}")
        assert 0.5 <= rms <= 1.6
    assert np.all(np.abs(np.concatenate(zf)) < 3.0)
    assert np.all(np.abs(np.concatenate(zc)) < 4.0)
    # held-out LEDs through pixart filter + localize, sigma_mm from points.json, no alignment
    ratios = []
    for f in figs:
        tmp = tmp_path / f"s{f['seed']}"
        e, s = heldout_localisation(tmp, f["seed"], tmp / "marked_result.json")
        assert len(e) > 200
        ratios.append(e / s)
        print(f"seed {f['seed']}: held-out LEDs, error p50 / p95 {np.median(e):.2f} / {np.percentile(e, 95):.2f} mm,"
              f" sigma_mm p50 {np.median(s):.2f}, RMS error/sigma {np.sqrt(np.mean((e / s) ** 2)):.2f}")
    assert 0.5 <= float(np.sqrt(np.mean(np.concatenate(ratios) ** 2))) <= 1.6


# --- the table of docs/plan.md ----------------------------------------------------------------

def _fmt(e: np.ndarray, s: np.ndarray) -> str:
    return (f"{np.median(e):.2f} / {np.percentile(e, 95):.2f} / {e.max():.2f} | "
            f"{np.median(s):.2f} / {np.percentile(s, 95):.2f} | {np.sqrt(np.mean((e / s) ** 2)):.2f}")


def main(argv: list[str]) -> int:
    import tempfile

    seeds = [int(a) for a in argv] or [3, 11, 12, 13]
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds:
            f = night_figures(Path(tmp) / f"s{seed}", seed)
            for name in ("floor", "marked"):
                r = f[name]
                print(f"seed {seed} {name}: {r['status']}, outliers {r['outliers']}, frame sigma "
                      f"{r['frame']['sigma']}, frame error (tx, ty mm, rz mrad) "
                      f"{np.round(r['frame_error'], 2).tolist()}; at 0.45 m: error "
                      f"{np.round(r['floor_frame'][0], 2).tolist()} sigma {np.round(r['floor_frame'][1], 2).tolist()}",
                      flush=True)
                for h in HEIGHTS:
                    print(f"| {seed} | {name} | {h:.2f} m | {_fmt(r['heights'][h]['err'], r['heights'][h]['sig'])} |",
                          flush=True)
            e, s = heldout_localisation(Path(tmp) / f"s{seed}", seed, Path(tmp) / f"s{seed}" / "marked_result.json")
            print(f"seed {seed} marked, held-out LEDs localised (pixart localize, sigma_mm): {len(e)} | "
                  f"{_fmt(e, s)}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))


def test_frame_gate_names_a_missing_floor_plane_in_words() -> None:
    """A job whose reference_frame asks for a floor plane it does not have (a hand-written job,
    or one from before job refused marks without a floor): the verdict's reason says what is
    missing, not 'reference frame n/a sigma > 5 sigma'."""
    from pixart_cli.solve.gates import frame_gate
    from pixart_cli.solve.result import reason
    asked = "rig frame, anchored by the camera pose priors, x, y and yaw from 2 presses on marked floor points"
    gates = frame_gate(None, None, None, asked, "rig frame, anchored by the camera pose priors",  # type: ignore[arg-type]
                       {"max_frame_sigma": 5.0})
    assert [g.passed for g in gates] == [False]
    text = reason(gates)
    assert "n/a" not in text and "no floor plane" in text and text.startswith("reference frame: ")
