"""Jobs the real visgeom loads and solves (docs/visgeom.md): :func:`for_visgeom` rewrites a job and
its ir_data files so that visgeom's reader accepts them, with pixart's meaning kept in fields visgeom
ignores. Used by ``pixart job`` (pixart_cli/job/stage.py) and the visgeom export
(pixart_cli/export/visgeom.py).

visgeom (``calib``, BKhomutenko/visgeom) reads every point of an observation as ``[u, v]`` and
indexes the board by position, refuses ``init`` on a transformation with ``prior: true``, reads
every sequence value, and initialises a board pose only from a whole board (its four outer corners).
So :func:`for_visgeom`:

- keeps whole observations in the block; an observation with absent points goes to a block of its
  own for that camera and set of present points (``object.points`` the present board points, and
  ``object.board_index`` their indices in the whole board, which pixart reads to put the blocks of
  one camera and chain back together; a data file per set of absent points, e.g.
  ``job_data_missing_0.json``); ``stderr`` keeps 0 for unknown;
- sets ``init`` to ``"none"`` where it names a transformation with a prior, or to the block's
  sequence when that has no prior (visgeom initialises the frames not yet initialised from it);
- puts observations visgeom could not start (a press without value and without a whole-board view
  in a block that initialises it, a press the solve did not use) and blocks without observations in
  ``pixart_ir_data`` blocks, which visgeom skips (an unknown type) and pixart reads as ``ir_data``;
- writes a start value for every sequence index: ``unused`` lists the indices whose value is a
  placeholder (``pixart solve`` initialises them from the data, as it did ``null``);
- writes 0 for an unknown intrinsic sigma in ``values_sigma`` (``null`` before; both mean "no prior");
- says what it moved in the job's ``notes``.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import PurePath
from typing import Any

from pixart_cli import geometry

PLACEHOLDER = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]   # visgeom's own start for a board pose it has not initialised
OBS_TYPES = ("ir_data", "pixart_ir_data")
PIXART_ONLY = "pixart_ir_data"


def _seq_of(block: dict[str, Any], globals_: set[str]) -> str | None:
    seqs = [ln.get("name") for ln in block.get("transform_chain", []) if ln.get("name") not in globals_]
    return seqs[0] if len(seqs) == 1 else None


def _file_name(stem_file: str, missing: tuple[int, ...], pixart_only: bool) -> str:
    p = PurePath(stem_file)
    stem = p.stem.removesuffix("_pixart")   # a file this function named: back to visgeom's
    if not missing and not pixart_only and stem == p.stem:
        return stem_file
    tag = ("_missing_" + "_".join(map(str, missing)) if missing else "") + ("_pixart" if pixart_only else "")
    return str(p.with_name(stem + tag + (p.suffix or ".json")))


_Frames = dict[int, dict[str, Any]]   # frame index -> one camera's observation in that frame


def for_visgeom(job: dict[str, Any], read_data: Callable[[str], Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(job, data files name -> JSON content) that visgeom loads, from ``job`` and its ir_data files
    (``read_data(name)``: a data file's content). Raises ValueError for a data file that is not a
    list of frames (``pixart solve`` names the place)."""
    job = copy.deepcopy(job)
    notes: list[str] = list(job.get("notes") or [])
    trans = {t["name"]: t for t in job.get("transformations", []) if isinstance(t, dict) and "name" in t}
    globals_ = {n for n, t in trans.items() if t.get("global", True)}
    contents = _read_frames(job, read_data)
    n_frames = max((len(c) for c in contents.values()), default=0)
    valued = _fill_sequences(trans, n_frames, notes)
    sorted_obs = _sort_observations(job, contents, trans, globals_, valued)
    starts = _Starts(globals_, {n: bool(t.get("prior")) for n, t in trans.items()},
                     {init for _, _, init, _ in sorted_obs.pending if init in globals_})
    out = _DataFiles(n_frames)
    visgeom_full, pixart_blocks = _place_observations(sorted_obs, starts, out)
    empty = _empty_camera_blocks(job, contents, visgeom_full + pixart_blocks, out)
    job["data"] = visgeom_full + sorted_obs.others + pixart_blocks + empty
    if out.moved:
        notes.append(f"{out.moved} observations are in pixart_ir_data blocks, which visgeom skips: "
                     "their board poses have no start value visgeom can use (seen only with absent points, "
                     "or not solved)")
    if empty:
        notes.append(f"{len(empty)} cameras have no observation visgeom can use (pixart_ir_data blocks)")
    for c in job.get("cameras", []):
        if isinstance(c.get("values_sigma"), list):
            c["values_sigma"] = [0.0 if s is None else s for s in c["values_sigma"]]
    if notes:
        job["notes"] = list(dict.fromkeys(notes))
    return _no_null(job, "job"), {k: _no_null(v, k) for k, v in out.files.items()}


def _is_observed(blk: Any, contents: dict[str, list[Any]]) -> bool:
    """``blk`` is an observation block whose data file was read."""
    return isinstance(blk, dict) and blk.get("type") in OBS_TYPES and blk.get("data_file") in contents


def _read_frames(job: dict[str, Any], read_data: Callable[[str], Any]) -> dict[str, list[Any]]:
    """The frames of every data file an observation block names, read once; a file not found is left
    out (its blocks stay as they are)."""
    contents: dict[str, list[Any]] = {}
    for blk in job.get("data", []):
        if isinstance(blk, dict) and blk.get("type") in OBS_TYPES and blk.get("data_file") not in contents:
            content = read_data(blk["data_file"])
            if content is None:   # not found: the block stays as it is
                continue
            if not isinstance(content, list):
                raise ValueError(f"{blk['data_file']}: expected a JSON array, one entry per frame")
            contents[blk["data_file"]] = content
    return contents


def _fill_sequences(trans: dict[str, dict[str, Any]], n_frames: int, notes: list[str]) -> dict[str, set[int]]:
    """Gives every sequence with a prior a start value for every index (the nearest solved value, or
    visgeom's placeholder), listing the placeholders in ``unused`` and in ``notes``; returns each
    sequence's solved indices."""
    valued: dict[str, set[int]] = {}
    for name, t in trans.items():
        if t.get("global", True):
            continue
        vals = t.get("value")
        if not t.get("prior") or vals is None:
            continue
        unused = set(t.get("unused") or [])
        have = [k for k, v in enumerate(vals) if v is not None and k not in unused]
        out_vals = []
        for k in range(max(len(vals), n_frames)):
            v = vals[k] if k < len(vals) else None
            if v is None:
                near = min(have, key=lambda g: abs(g - k)) if have else None
                v = list(vals[near]) if near is not None else list(PLACEHOLDER)
                unused.add(k)
            if t.get("height_m") is not None and len(v) == 3:   # visgeom reads [x, y, theta] at z = 0
                v = geometry.format_transform(geometry.parse_transform(v, z=float(t["height_m"])), 6)
            out_vals.append([float(x) for x in v])
        t["value"] = out_vals
        if unused:
            t["unused"] = sorted(unused)
            notes.append(f"{name}: indices {_ranges(sorted(unused))} were not solved; their value is only a "
                         "start (pixart solve initialises them from the data; visgeom does not see their "
                         "observations)")
        elif "unused" in t:
            del t["unused"]
        valued[name] = set(range(len(out_vals))) - unused
    return valued


@dataclass
class _Sorted:
    """A job's blocks sorted by what visgeom can do with their observations."""
    others: list[dict[str, Any]] = field(default_factory=list)   # not observation blocks: as they are
    pending: list[tuple[dict[str, Any], _Frames, str, str | None]] = field(default_factory=list)
    # ^ (block, whole views visgeom may use, visgeom-safe init, sequence)
    later: list[tuple[dict[str, Any], str, str | None, _Frames]] = field(default_factory=list)
    # ^ (block, "pixart" (visgeom cannot use) or "partial" (absent points), sequence, views)
    inited: dict[str, set[int]] = field(default_factory=dict)   # sequence -> indices with a start


def _sort_observations(job: dict[str, Any], contents: dict[str, list[Any]], trans: dict[str, dict[str, Any]],
                       globals_: set[str], valued: dict[str, set[int]]) -> _Sorted:
    """Sorts every observation block's views into whole views visgeom may use, whole views it cannot
    (the solve did not use their board pose) and partial views, one group per set of present points."""
    s = _Sorted(inited={q: set(v) for q, v in valued.items()})
    cam_names = [c.get("name") for c in job.get("cameras", [])]
    for blk in job.get("data", []):
        if not _is_observed(blk, contents):
            s.others.append(blk)
            continue
        frames = _views_of(blk, contents[blk["data_file"]], cam_names)
        seq = _seq_of(blk, globals_)
        n = len(blk["object"]["points"])
        groups = _by_present(frames)
        full = tuple(range(n))
        init = _visgeom_init(blk, seq, trans)
        whole = groups.pop(full, {})
        unusable = {f for f in whole if seq in valued and f not in valued[seq]}
        good = {f: ob for f, ob in whole.items() if f not in unusable}
        if not good:
            s.later.append((blk, "pixart", None, dict(whole)))
        else:
            s.pending.append((blk, good, init, seq))
            if init == seq and seq is not None:
                s.inited.setdefault(seq, set()).update(good)
            if unusable:
                s.later.append((blk, "pixart", None, {f: whole[f] for f in unusable}))
        for fr in groups.values():
            s.later.append((blk, "partial", seq, fr))
    return s


def _views_of(blk: dict[str, Any], content: list[Any], cam_names: list[Any]) -> _Frames:
    """The block's camera's observation in each frame of its data file (a camera named by its index
    in the job's cameras counts)."""
    out: _Frames = {}
    for f, entry in enumerate(content):
        for ob in entry if isinstance(entry, list) else []:
            c = ob.get("camera") if isinstance(ob, dict) else None
            if isinstance(c, int) and not isinstance(c, bool) and 0 <= c < len(cam_names):
                c = cam_names[c]
            if c == blk.get("camera"):
                out[f] = ob
    return out


def _by_present(frames: _Frames) -> dict[tuple[int, ...], _Frames]:
    """``frames`` grouped by the indices of their present points (views without any left out)."""
    groups: dict[tuple[int, ...], _Frames] = {}
    for f, ob in frames.items():
        pts = ob.get("points")
        present = tuple(k for k, p in enumerate(pts) if p is not None) if isinstance(pts, list) else ()
        if present:
            groups.setdefault(present, {})[f] = ob
    return groups


def _visgeom_init(blk: dict[str, Any], seq: str | None, trans: dict[str, dict[str, Any]]) -> str:
    """The block's ``init`` visgeom accepts: a transformation with a prior becomes the block's
    sequence when that has none, else ``"none"``."""
    init = blk.get("init", "none")
    if init != "none" and trans.get(init, {}).get("prior"):
        init = seq if seq is not None and not trans.get(seq, {}).get("prior") else "none"
    return init


@dataclass(frozen=True)
class _Starts:
    """What visgeom has a start value for."""
    globals_: set[str]
    prior: dict[str, bool]        # transformation -> has a prior value
    g_init: set[str]       # global transformations a whole-view block initialises

    def chain_ok(self, blk: dict[str, Any]) -> bool:
        """Every global transform of the chain has a start visgeom can use: a prior value, or a
        whole-view block initialises it (else visgeom refuses the block's init or uses garbage)."""
        return all(self.prior.get(ln.get("name")) or ln.get("name") in self.g_init
                   for ln in blk.get("transform_chain", []) if ln.get("name") in self.globals_)

    def starts_pose(self, blk: dict[str, Any], seq: str, present: tuple[int, ...]) -> bool:
        """visgeom can start the board pose of ``seq`` from a partial view with these present points:
        the sequence has no prior, the points hold the origin, +x and +y, and the chain has a start."""
        return not (self.prior.get(seq) or init_corners(blk["object"]["points"], present) is None
                    or not self.chain_ok(blk))


class _DataFiles:
    """The data files of the converted job, filled block by block."""

    def __init__(self, n_frames: int) -> None:
        self.n_frames = n_frames
        self.files: dict[str, list[list[dict[str, Any]]]] = {}
        self.moved = 0   # observations put in pixart_ir_data blocks

    def block(self, blk: dict[str, Any], frames: _Frames, present: tuple[int, ...],
              pixart_only: bool, init: str) -> dict[str, Any]:
        """A copy of ``blk`` for the ``present`` points of ``frames`` (written to a data file of its
        own when points are absent or it is a pixart_ir_data block), ``init`` its init."""
        n = len(blk["object"]["points"])
        missing = tuple(k for k in range(n) if k not in present)
        name = _file_name(blk["data_file"], missing, pixart_only)
        table = self.files.setdefault(name, [[] for _ in range(self.n_frames)])
        for f, ob in frames.items():
            entry: dict[str, Any] = {"camera": blk["camera"], "points": [ob["points"][k] for k in present]}
            se = ob.get("stderr")
            if isinstance(se, list) and len(se) == n:
                entry["stderr"] = [0.0 if se[k] is None else se[k] for k in present]
            table[f].append(entry)
        if pixart_only:
            self.moved += len(frames)
        out = copy.deepcopy(blk)
        out["type"] = PIXART_ONLY if pixart_only else "ir_data"
        out["init"] = init
        out["data_file"] = name
        _present_object(out["object"], blk["object"], present)
        return out


def _present_object(obj: dict[str, Any], whole_obj: dict[str, Any], present: tuple[int, ...]) -> None:
    """Rewrites ``obj`` (a copy of the board ``whole_obj``) to its ``present`` points: their board
    indices for pixart, and the four corners visgeom reads."""
    n = len(whole_obj["points"])
    obj["points"] = [whole_obj["points"][k] for k in present]
    whole = whole_obj.get("board_index") or list(range(n))
    if list(present) != list(range(n)) or "board_index" in whole_obj:
        obj["board_index"] = [int(whole[k]) for k in present]   # pixart: the LEDs' board indices
    corners = init_corners(whole_obj["points"], present)
    remap: dict[Any, int] = {k: i for i, k in enumerate(present)}
    for key in ("corner_ul", "corner_ur", "corner_bl", "corner_br"):   # visgeom reads all four
        if corners is not None:
            obj[key] = corners[key]
        else:
            obj[key] = remap.get(whole_obj.get(key), 0) if present else 0


def _place_observations(s: _Sorted, starts: _Starts, out: _DataFiles
                        ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(visgeom's blocks, pixart_ir_data blocks): whole views with init first (they allocate the
    sequence), then partial views visgeom starts a board pose from, then the views whose board pose
    has a start; the views without one go to pixart_ir_data blocks."""
    pixart_blocks: list[dict[str, Any]] = []
    partial: list[tuple[dict[str, Any], str | None, tuple[int, ...], _Frames]] = []
    for blk, kind, seq, fr in s.later:
        for present, sub in _by_present(fr).items():
            if kind == "partial":
                partial.append((blk, seq, present, sub))
            else:
                pixart_blocks.append(out.block(blk, sub, present, True, "none"))
    starters: list[dict[str, Any]] = []
    for blk, seq, present, sub in partial:     # a partial view with origin, +x and +y points starts a pose
        if seq is None or not starts.starts_pose(blk, seq, present):
            continue
        starters.append(out.block(blk, sub, present, False, seq))
        s.inited.setdefault(seq, set()).update(sub)
    first: list[dict[str, Any]] = []
    rest_blocks: list[dict[str, Any]] = []
    for blk, good, init, seq in s.pending:
        started, lost = _started_or_not(blk, good, tuple(range(len(blk["object"]["points"]))), seq, init,
                                        s.inited, starts, out)
        (first if init != "none" else rest_blocks).extend(started)
        pixart_blocks.extend(lost)
    for blk, seq, present, sub in partial:
        if seq is not None and starts.starts_pose(blk, seq, present):
            continue
        started, lost = _started_or_not(blk, sub, present, seq, "none", s.inited, starts, out)
        rest_blocks.extend(started)
        pixart_blocks.extend(lost)
    return first + starters + rest_blocks, pixart_blocks


def _started_or_not(blk: dict[str, Any], frames: _Frames, present: tuple[int, ...], seq: str | None, init: str,
                    inited: dict[str, set[int]], starts: _Starts, out: _DataFiles
                    ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """([a visgeom block of the views whose board pose and chain have a start], [a pixart_ir_data
    block of the others]), each list empty when it has no views."""
    ok = {f: ob for f, ob in frames.items()
          if starts.chain_ok(blk) and (seq is None or f in inited.get(seq, set()))}
    started = [out.block(blk, ok, present, False, init)] if ok else []
    lost = {f: ob for f, ob in frames.items() if f not in ok}
    return started, [out.block(blk, lost, present, True, "none")] if lost else []


def _empty_camera_blocks(job: dict[str, Any], contents: dict[str, list[Any]], placed: list[dict[str, Any]],
                         out: _DataFiles) -> list[dict[str, Any]]:
    """An (empty) pixart_ir_data block for each camera whose observations all went elsewhere: the
    solve reports it."""
    seen = {b["camera"] for b in placed}
    empty: list[dict[str, Any]] = []
    for blk in job.get("data", []):
        if _is_observed(blk, contents) and blk.get("camera") not in seen:
            seen.add(blk["camera"])
            empty.append(out.block(blk, {}, tuple(range(len(blk["object"]["points"]))), True, "none"))
    return empty


def init_corners(points: list[list[float]], present: tuple[int, ...]) -> dict[str, int] | None:
    """visgeom's corner indices (into ``present``) for which its board-pose start is right, or None.

    visgeom starts a board pose from ``corner_ul/ur/bl/br`` (estimateInitialGrid): the position of
    the UL point is the board's, UL->UR is its x axis and UL->BL, made perpendicular, its y axis.
    That holds when UL is the board origin, UR lies on +x and BL has y > 0 (BR = UR then gives the
    same scales); a board point at the origin and one on +x are needed."""
    P = [(list(p) + [0.0])[:3] for p in points]
    pts = [(i, P[k]) for i, k in enumerate(present)]
    o = [i for i, p in pts if all(abs(c) < 1e-12 for c in p)]
    x = [(p[0], i) for i, p in pts if abs(p[1]) < 1e-12 and abs(p[2]) < 1e-12 and p[0] > 1e-12]
    y = [(-p[1], p[0], i) for i, p in pts if p[1] > 1e-12 and abs(p[2]) < 1e-12]
    if not (o and x and y) or any(abs(p[2]) > 1e-12 for _, p in pts):
        return None
    ur = max(x)[1]
    return {"corner_ul": o[0], "corner_ur": ur, "corner_bl": min(y)[2], "corner_br": ur}


def _ranges(xs: list[int]) -> str:
    out, i = [], 0
    while i < len(xs):
        j = i
        while j + 1 < len(xs) and xs[j + 1] == xs[j] + 1:
            j += 1
        out.append(str(xs[i]) if i == j else f"{xs[i]}-{xs[j]}")
        i = j + 1
    return ", ".join(out)


def _no_null(x: Any, where: str) -> Any:
    """``x`` without None: dict entries with None dropped (every optional field defaults to None);
    a None inside a list is a bug of the conversion (ValueError naming the place)."""
    if isinstance(x, dict):
        return {k: _no_null(v, f"{where}.{k}") for k, v in x.items() if v is not None}
    if isinstance(x, list):
        if any(v is None for v in x):
            raise ValueError(f"{where}: null left in a list visgeom reads")
        return [_no_null(v, f"{where}[{i}]") for i, v in enumerate(x)]
    return x
