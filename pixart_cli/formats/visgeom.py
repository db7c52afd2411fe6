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


def for_visgeom(job: dict[str, Any], read_data: Callable[[str], Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(job, data files name -> JSON content) that visgeom loads, from ``job`` and its ir_data files
    (``read_data(name)``: a data file's content). Raises ValueError for a data file that is not a
    list of frames (``pixart solve`` names the place)."""
    job = copy.deepcopy(job)
    notes: list[str] = list(job.get("notes") or [])
    trans = {t["name"]: t for t in job.get("transformations", []) if isinstance(t, dict) and "name" in t}
    globals_ = {n for n, t in trans.items() if t.get("global", True)}
    # the frames of every data file, read once
    contents: dict[str, list[Any]] = {}
    for blk in job.get("data", []):
        if isinstance(blk, dict) and blk.get("type") in OBS_TYPES and blk.get("data_file") not in contents:
            content = read_data(blk["data_file"])
            if content is None:   # not found: the block stays as it is
                continue
            if not isinstance(content, list):
                raise ValueError(f"{blk['data_file']}: expected a JSON array, one entry per frame")
            contents[blk["data_file"]] = content
    n_frames = max((len(c) for c in contents.values()), default=0)
    # sequences: a start value for every index; `unused` the placeholders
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
    # observation blocks: whole observations, one block per set of present points, visgeom-safe init
    later: list[tuple[dict[str, Any], str, str | None, dict[int, dict[str, Any]]]] = []
    pending: list[tuple[dict[str, Any], dict[int, dict[str, Any]], str, str | None]] = []
    files: dict[str, list[list[dict[str, Any]]]] = {}
    inited = {s: set(v) for s, v in valued.items()}
    moved = {"observations": 0, "blocks": 0}
    others: list[dict[str, Any]] = []
    cam_names = [c.get("name") for c in job.get("cameras", [])]

    def frames_of(blk: dict[str, Any]) -> dict[int, dict[str, Any]]:
        out: dict[int, dict[str, Any]] = {}
        for f, entry in enumerate(contents[blk["data_file"]]):
            for ob in entry if isinstance(entry, list) else []:
                c = ob.get("camera") if isinstance(ob, dict) else None
                if isinstance(c, int) and not isinstance(c, bool) and 0 <= c < len(cam_names):
                    c = cam_names[c]
                if c == blk.get("camera"):
                    out[f] = ob
        return out

    def emit(blk: dict[str, Any], frames: dict[int, dict[str, Any]], present: tuple[int, ...],
             pixart_only: bool, init: str) -> dict[str, Any]:
        n = len(blk["object"]["points"])
        missing = tuple(k for k in range(n) if k not in present)
        name = _file_name(blk["data_file"], missing, pixart_only)
        table = files.setdefault(name, [[] for _ in range(n_frames)])
        for f, ob in frames.items():
            entry: dict[str, Any] = {"camera": blk["camera"], "points": [ob["points"][k] for k in present]}
            se = ob.get("stderr")
            if isinstance(se, list) and len(se) == n:
                entry["stderr"] = [0.0 if se[k] is None else se[k] for k in present]
            table[f].append(entry)
        out = copy.deepcopy(blk)
        out["type"] = PIXART_ONLY if pixart_only else "ir_data"
        out["init"] = init
        out["data_file"] = name
        obj = out["object"]
        obj["points"] = [blk["object"]["points"][k] for k in present]
        whole = blk["object"].get("board_index") or list(range(n))
        if list(present) != list(range(n)) or "board_index" in blk["object"]:
            obj["board_index"] = [int(whole[k]) for k in present]   # pixart: the LEDs' board indices
        corners = init_corners(blk["object"]["points"], present)
        remap = {k: i for i, k in enumerate(present)}
        for key in ("corner_ul", "corner_ur", "corner_bl", "corner_br"):   # visgeom reads all four
            if corners is not None:
                obj[key] = corners[key]
            else:
                obj[key] = remap.get(blk["object"].get(key), 0) if present else 0
        return out

    for blk in job.get("data", []):
        if not (isinstance(blk, dict) and blk.get("type") in OBS_TYPES and blk.get("data_file") in contents):
            others.append(blk)
            continue
        frames = frames_of(blk)
        seq = _seq_of(blk, globals_)
        n = len(blk["object"]["points"])
        groups: dict[tuple[int, ...], dict[int, dict[str, Any]]] = {}
        for f, ob in frames.items():
            pts = ob.get("points")
            present = tuple(k for k, p in enumerate(pts) if p is not None) if isinstance(pts, list) else ()
            if present:
                groups.setdefault(present, {})[f] = ob
        full = tuple(range(n))
        init = blk.get("init", "none")
        if init != "none" and trans.get(init, {}).get("prior"):
            init = seq if seq is not None and not trans.get(seq, {}).get("prior") else "none"
        whole = groups.pop(full, {})
        unusable = {f for f in whole if seq in valued and f not in valued[seq]}
        good = {f: ob for f, ob in whole.items() if f not in unusable}
        if not good:
            later.append((blk, "pixart", None, dict(whole)))
        else:
            pending.append((blk, good, init, seq))
            if init == seq and seq is not None:
                inited.setdefault(seq, set()).update(good)
            if unusable:
                later.append((blk, "pixart", None, {f: whole[f] for f in unusable}))
        for fr in groups.values():
            later.append((blk, "partial", seq, fr))
    trans_prior = {n: bool(t.get("prior")) for n, t in trans.items()}
    g_init = {init for _, _, init, _ in pending if init in globals_}

    def chain_ok(blk: dict[str, Any]) -> bool:
        """Every global transform of the chain has a start visgeom can use: a prior value, or a
        whole-view block initialises it (else visgeom refuses the block's init or uses garbage)."""
        return all(trans_prior.get(ln.get("name")) or ln.get("name") in g_init
                   for ln in blk.get("transform_chain", []) if ln.get("name") in globals_)

    first: list[dict[str, Any]] = []    # whole views with init (they allocate the sequence first)
    starters: list[dict[str, Any]] = []  # partial views visgeom can start a board pose from
    rest_blocks: list[dict[str, Any]] = []
    pixart_blocks: list[dict[str, Any]] = []
    partial: list[tuple[dict[str, Any], str | None, tuple[int, ...], dict[int, dict[str, Any]]]] = []
    for blk, kind, seq, fr in later:
        by_present: dict[tuple[int, ...], dict[int, dict[str, Any]]] = {}
        for f, ob in fr.items():
            by_present.setdefault(tuple(k for k, p in enumerate(ob["points"]) if p is not None), {})[f] = ob
        for present, sub in by_present.items():
            if kind == "partial":
                partial.append((blk, seq, present, sub))
            else:
                pixart_blocks.append(emit(blk, sub, present, True, "none"))
                moved["observations"] += len(sub)
    for blk, seq, present, sub in partial:     # a partial view with origin, +x and +y points starts a pose
        if (seq is None or trans_prior.get(seq) or init_corners(blk["object"]["points"], present) is None
                or not chain_ok(blk)):
            continue
        starters.append(emit(blk, sub, present, False, seq))
        inited.setdefault(seq, set()).update(sub)
    for blk, good, init, seq in pending:
        n = len(blk["object"]["points"])
        start = {f: ob for f, ob in good.items()
                 if chain_ok(blk) and (seq is None or f in inited.get(seq, set()))}
        if start:
            (first if init != "none" else rest_blocks).append(emit(blk, start, tuple(range(n)), False, init))
        lost = {f: ob for f, ob in good.items() if f not in start}
        if lost:
            pixart_blocks.append(emit(blk, lost, tuple(range(n)), True, "none"))
            moved["observations"] += len(lost)
    for blk, seq, present, sub in partial:
        if not (seq is None or trans_prior.get(seq) or init_corners(blk["object"]["points"], present) is None
                or not chain_ok(blk)):
            continue
        ok = {f: ob for f, ob in sub.items()
              if chain_ok(blk) and (seq is None or f in inited.get(seq, set()))}
        if ok:
            rest_blocks.append(emit(blk, ok, present, False, "none"))
        lost = {f: ob for f, ob in sub.items() if f not in ok}
        if lost:
            pixart_blocks.append(emit(blk, lost, present, True, "none"))
            moved["observations"] += len(lost)
    visgeom_full = first + starters + rest_blocks
    # a camera whose observations all went elsewhere keeps an (empty) pixart block: the solve reports it
    seen = {b["camera"] for b in visgeom_full + pixart_blocks}
    for blk in job.get("data", []):
        if (isinstance(blk, dict) and blk.get("type") in OBS_TYPES and blk.get("data_file") in contents
                and blk.get("camera") not in seen):
            seen.add(blk["camera"])
            pixart_blocks.append(emit(blk, {}, tuple(range(len(blk["object"]["points"]))), True, "none"))
            moved["blocks"] += 1
    job["data"] = visgeom_full + others + pixart_blocks
    if moved["observations"]:
        notes.append(f"{moved['observations']} observations are in pixart_ir_data blocks, which visgeom skips: "
                     "their board poses have no start value visgeom can use (seen only with absent points, "
                     "or not solved)")
    if moved["blocks"]:
        notes.append(f"{moved['blocks']} cameras have no observation visgeom can use (pixart_ir_data blocks)")
    for c in job.get("cameras", []):
        if isinstance(c.get("values_sigma"), list):
            c["values_sigma"] = [0.0 if s is None else s for s in c["values_sigma"]]
    if notes:
        job["notes"] = list(dict.fromkeys(notes))
    return _no_null(job, "job"), {k: _no_null(v, k) for k, v in files.items()}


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
