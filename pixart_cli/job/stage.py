"""``pixart job``: a visgeom-style job from a rig and its board observations (docs/job_solve.md).

The job has one sequence ``T_ref_board`` (one board pose per press, the reference frame is the rig's),
one global transform ``T_ref_<camera>`` per camera (its pose guess as initial value and soft prior),
and one ``ir_data`` block per camera with the chain ``[{T_ref_<cam>, direct: false},
{T_ref_board, direct: true}]``, i.e. ``X_cam = T_ref_cam^-1 T_ref_board X_board``. All blocks share
one data file beside the job: a JSON array, one entry per press, each a list of
``{camera, points: [[u, v] | null, ...], stderr: [px | null, ...]}``.
"""

from __future__ import annotations

import logging
from collections import Counter
from typing import Any

from pixart_cli.errors import InvalidInput
from pixart_cli.formats.visgeom import for_visgeom
from pixart_cli.job.marks import job_marks
from pixart_cli.models.result import Result, ResultCamera
from pixart_cli.models.rig import FloorMark, Rig, RigCamera
from pixart_cli.models.sets import Sets

log = logging.getLogger(__name__)

BOARD = "T_ref_board"


def pose_name(camera: str) -> str:
    """Name of the global transformation holding camera ``camera``'s pose T_ref_cam."""
    return f"T_ref_{camera}"


def board_sequences(rig: Rig, sets: Sets, floor: bool = False
                    ) -> tuple[dict[int, str], dict[str, float | None]]:
    """(press -> board sequence name, sequence name -> floor height or None) for the sets' sessions.

    Presses of free sessions (and of sessions the sets do not list) are 6-DoF poses of ``T_ref_board``;
    those of a floor session are flat 3-DoF poses of ``T_ref_board_floor`` (``..._floor_<i>`` for
    the i-th further height) at their session's height. ``floor``: every press is flat at the rig's
    ``board.height_m`` (the older ``job --floor``)."""
    if floor:
        if rig.board.height_m is None:
            raise InvalidInput("rig: board.height_m is needed for floor-constrained board poses")
        return {}, {BOARD: float(rig.board.height_m)}
    mount = {s.name: s for s in sets.sessions}
    levels: list[float] = []
    for s in sets.sessions:
        if s.mount == "floor":
            h = s.board_height_m if s.board_height_m is not None else rig.board.height_m
            if h is None:
                raise InvalidInput(f"sets: session {s.name!r} is a floor session without a board height "
                                   "(set board.height_m in the rig)")
            if not any(abs(h - v) < 1e-9 for v in levels):
                levels.append(float(h))
    name_of = {h: f"{BOARD}_floor" + (f"_{i}" if i else "") for i, h in enumerate(levels)}
    seq_of: dict[int, str] = {}
    for p in sets.presses:
        ps = mount.get(p.session)
        if ps is not None and ps.mount == "floor":
            h = ps.board_height_m if ps.board_height_m is not None else rig.board.height_m
            seq_of[p.press] = next(n for v, n in name_of.items() if abs(v - float(h)) < 1e-9)  # type: ignore[arg-type]
    count = Counter(seq_of.get(p.press, BOARD) for p in sets.presses)
    heights: dict[str, float | None] = {}
    if len(seq_of) < len(sets.presses) or not seq_of:
        heights[BOARD] = None
    for h, n in name_of.items():
        if n in seq_of.values():
            heights[n] = h
    # the sequence with most presses first: the solve places the cameras from it, the others
    # then only need to see placed cameras (not overlap among themselves)
    order = sorted(heights, key=lambda n: -count.get(n, 0))
    return seq_of, {n: heights[n] for n in order}


def build(rig: Rig, sets: Sets, init_from: Result | None = None,
          data_name: str = "job_data.json", *, floor: bool = False,
          marks: list[FloorMark] | None = None) -> tuple[dict, dict[str, Any]]:
    """The visgeom job (dict) and its data files (name -> JSON content) for ``rig`` and ``sets``.

    ``init_from``: an earlier result whose intrinsics and camera poses become the initial values
    (priors keep the rig's sigmas). ``floor``: board poses flat at ``rig.board.height_m`` (3 DoF).
    Cameras of the rig with no observation stay in the job (the solve reports them, and its
    min_observations gate rejects the result). ``marks``: presses on marked floor points
    (``--mark``; None: the rig's ``floor_marks``), written as the job's ``floor_marks``.
    """
    seq_of, heights = board_sequences(rig, sets, floor)
    frames_of, seen_in, seen = _press_frames(rig, sets, seq_of, heights)
    for c in rig.cameras:
        if not seen.get(c.name):
            log.warning("camera %s has no board observation in the sets", c.name)
    if not seen:
        raise InvalidInput("sets: no board observation of any rig camera")
    used = list(rig.cameras)   # a camera without observations stays: the solve reports it
    anchored = any(c.pose_guess is not None for c in used)
    ref_cam = next(c.name for c in used if seen.get(c.name))
    prev = {c.name: c for c in init_from.cameras} if init_from is not None else {}
    data_names = _data_file_names(data_name, heights)
    transformations = _board_transformations(heights)
    transformations += [_camera_pose(cam, prev.get(cam.name), anchored, ref_cam) for cam in used]
    job = {"comment": f"written by pixart job from rig {rig.name or ''!s}".strip(),
           "reference_frame": _reference_frame(heights, anchored, ref_cam),
           "transformations": transformations,
           "cameras": [_camera_entry(rig, cam, prev.get(cam.name)) for cam in used],
           "data": _data_blocks(rig, used, heights, seen_in, data_names)}
    default = BOARD if BOARD in heights else next(iter(heights))
    seq_for = {p.press: seq_of.get(p.press, default) for p in sets.presses}
    complete = _solvable_presses(sets)
    fm = job_marks(rig, sets, marks, seq_for, {o.press for o in sets.observations}, complete,
                   floored=any(h is not None for h in heights.values()))
    if fm:
        job["floor_marks"] = fm
        job["reference_frame"] = _marked_frame(str(job["reference_frame"]), len(fm))
    files = {data_names[seq]: frames_of[seq] for seq in heights}
    return for_visgeom(job, files.__getitem__)   # what the real visgeom loads (docs/visgeom.md)


def _solvable_presses(sets: Sets) -> set[int]:
    """Presses the solve can place (solve/init.py): a complete (every LED) view in some camera
    (PnP), or partial views of 3 or more LEDs in two or more cameras (P3P refined over them)."""
    out: set[int] = set()
    partial: dict[int, set[int]] = {}
    for o in sets.observations:
        n = sum(q is not None for q in o.points)
        if o.points and n == len(o.points):
            out.add(o.press)
        elif n >= 3:
            partial.setdefault(o.press, set()).add(o.camera_id)
    return out | {k for k, cams in partial.items() if len(cams) >= 2}


def _press_frames(rig: Rig, sets: Sets, seq_of: dict[int, str], heights: dict[str, float | None]
                  ) -> tuple[dict[str, list[list[dict[str, Any]]]], dict[str, set[str]], dict[str, int]]:
    """The data file entries of each board sequence, one list per press (``frames_of``), the
    cameras seen in each sequence (``seen_in``) and the observation count per camera (``seen``)."""
    by_id = rig.camera_by_id()
    by_name = {c.name: c for c in rig.cameras}
    n_press = max((p.press for p in sets.presses), default=-1) + 1
    n_press = max(n_press, max((o.press for o in sets.observations), default=-1) + 1)
    frames_of: dict[str, list[list[dict[str, Any]]]] = {n: [[] for _ in range(n_press)] for n in heights}
    seen_in: dict[str, set[str]] = {n: set() for n in heights}
    seen: dict[str, int] = {}
    for i, obs in enumerate(sets.observations):
        cam = by_id.get(obs.camera_id) or (by_name.get(obs.camera) if obs.camera else None)
        if cam is None:
            raise InvalidInput(f"sets: observations[{i}]: camera id {obs.camera_id} is not in the rig")
        if len(obs.points) != len(rig.board.points_m):
            raise InvalidInput(f"sets: observations[{i}]: {len(obs.points)} points, the rig's board "
                               f"has {len(rig.board.points_m)}")
        entry: dict[str, Any] = {"camera": cam.name, "points": [list(p) if p else None for p in obs.points]}
        if any(s is not None for s in obs.stderr_px):
            entry["stderr"] = list(obs.stderr_px)
        seq = seq_of.get(obs.press, BOARD if BOARD in heights else next(iter(heights)))
        frames_of[seq][obs.press].append(entry)
        seen_in[seq].add(cam.name)
        seen[cam.name] = seen.get(cam.name, 0) + 1
    return frames_of, seen_in, seen


def _data_file_names(data_name: str, heights: dict[str, float | None]) -> dict[str, str]:
    """The data file of each board sequence: ``data_name`` for the free board (or a lone sequence),
    ``<stem>_<suffix>.json`` for each floor sequence beside it."""
    stem = data_name[:-5] if data_name.endswith(".json") else data_name
    return {seq: data_name if seq == BOARD or len(heights) == 1 else f"{stem}_{seq[len(BOARD) + 1:]}.json"
            for seq in heights}


def _board_transformations(heights: dict[str, float | None]) -> list[dict[str, Any]]:
    """One non-global transformation per board sequence (a floor sequence with its height)."""
    out: list[dict[str, Any]] = []
    for seq, h in heights.items():
        board: dict[str, Any] = {"name": seq, "global": False, "constant": False, "prior": False}
        if h is not None:
            board["height_m"] = h
        out.append(board)
    return out


def _camera_entry(rig: Rig, cam: RigCamera, old: ResultCamera | None) -> dict[str, Any]:
    """The job's camera: the rig's model and intrinsics (``old``'s values when it has the same model)."""
    values = list(old.values) if old is not None and old.model == cam.model else list(cam.values)
    jc: dict[str, Any] = {"name": cam.name, "type": cam.model, "constant": False, "value": values,
                          "camera_id": cam.camera_id, "image_width": rig.image.width,
                          "image_height": rig.image.height}
    if cam.fixed:
        jc["fixed"] = list(cam.fixed)
    if cam.values_sigma is not None:
        jc["values_sigma"] = list(cam.values_sigma)
    return jc


def _camera_pose(cam: RigCamera, old: ResultCamera | None, anchored: bool, ref_cam: str
                 ) -> dict[str, Any]:
    """The global transformation T_ref_<cam>: initialised from ``old`` or the pose guess, the guess
    as its prior; without any guess in the rig the reference camera ``ref_cam`` is held at identity."""
    import numpy as np

    from pixart_cli import geometry

    tr: dict[str, Any] = {"name": pose_name(cam.name), "global": True, "constant": False,
                          "prior": False}
    guess = cam.pose_guess
    if old is not None:
        tr["prior"] = True
        tr["value"] = geometry.format_transform(np.asarray(old.T_ref_cam), 6)
    elif guess is not None:
        tr["prior"] = True
        tr["value"] = list(guess.value)
    if guess is not None:
        tr["prior_sigma_m"] = guess.sigma_m3()
        tr["prior_sigma_rad"] = guess.sigma_rad3()
        if old is not None:   # the prior mean stays the rig's guess; the result only initialises
            tr["prior_value"] = list(guess.value)
    elif not anchored and cam.name == ref_cam:
        tr.update(constant=True, prior=True, value=[0.0] * 6)
    return tr


def _data_blocks(rig: Rig, used: list[RigCamera], heights: dict[str, float | None],
                 seen_in: dict[str, set[str]], data_names: dict[str, str]) -> list[dict[str, Any]]:
    """One ``ir_data`` block per camera and board sequence it is seen in (the first sequence keeps
    every camera); the first block of a sequence initialises it, the others their camera."""
    pts = [list(map(float, p)) for p in rig.board.points_m]
    blocks: list[dict[str, Any]] = []
    inited: set[str] = set()
    for cam in used:
        for si, seq in enumerate(heights):
            if si and cam.name not in seen_in[seq]:
                continue   # the first sequence keeps every camera (the solve reports unseen ones)
            first = seq not in inited
            inited.add(seq)
            blocks.append({
                "type": "ir_data", "camera": cam.name,
                "transform_chain": [{"name": pose_name(cam.name), "direct": False},
                                    {"name": seq, "direct": True}],
                "init": seq if first else pose_name(cam.name),
                "parameters": [],
                "object": {"type": "ir_board", "points": pts, "corner_ul": 0, "corner_bl": 1,
                           "corner_br": 2, "corner_ur": 3},
                "image_width": rig.image.width, "image_height": rig.image.height,
                "data_file": data_names[seq],
            })
    return blocks


def _reference_frame(heights: dict[str, float | None], anchored: bool, ref_cam: str) -> str:
    """The job's ``reference_frame`` text: what fixes the frame the solve's poses are in."""
    ref = ("rig frame, anchored by the camera pose priors" if anchored
           else f"camera {ref_cam} (no pose guesses in the rig)")
    flat = sorted({h for h in heights.values() if h is not None})
    if flat and not anchored:
        ref += f", and the floor plane of the board poses (board at z = {', '.join(map(str, flat))} m)"
    elif flat:
        ref = ("floor frame: roll, pitch and z from the floor plane of the flat board poses (z = "
               f"{', '.join(f'{h:g}' for h in flat)} m above the floor), x, y and yaw anchored by the "
               "camera pose priors")
    return ref


def _marked_frame(ref: str, n: int) -> str:
    """The reference frame text when ``n`` marked presses fix x, y and yaw."""
    head = ref.split(", x, y and yaw anchored by")[0] if ref.startswith("floor frame") else ref
    return f"{head}, x, y and yaw from {n} presses on marked floor points"
