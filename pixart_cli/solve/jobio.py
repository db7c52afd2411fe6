"""Reading a visgeom job into plain arrays: transforms, cameras, observation blocks (docs/job_solve.md).

Everything a job refers to is checked here with one-line errors naming the JSON path: unknown camera
types, wrong value counts, chains without exactly one sequence, missing data files, constant without
prior, unsupported blocks. Relative paths resolve against the job's folder first, then the cwd.
"""

from __future__ import annotations

import functools
import itertools
import logging
from pathlib import Path
from typing import Any

import numpy as np

from pixart_cli import cameras, geometry, io
from pixart_cli.errors import InvalidInput, UnsupportedInput
from pixart_cli.models.job import ImagesBlock, IrDataBlock, Job, TransformationPriorBlock
from pixart_cli.solve.images import images_block
from pixart_cli.solve.specs import (
    BlockSpec,
    CamSpec,
    MarkSpec,
    ParsedJob,
    PoseSpec,
    SeqSpec,
    resolve_path,
)

log = logging.getLogger(__name__)

DEFAULT_LOSS = "huber"   # when the job names none (visgeom has no robust loss; linear is selectable)
KNOWN_BLOCKS = ("images", "ir_data", "pixart_ir_data", "transformation_prior")
UNSUPPORTED_BLOCKS = ("odometry",)


MAX_PIXEL = 1e6
"""The largest |u|, |v| or stderr a data file may hold, px (any sensor is far smaller; beyond
this the solver's squares overflow)."""


def _sigma3(value: float | list[float] | None) -> np.ndarray | None:
    if value is None:
        return None
    return np.asarray(value if isinstance(value, list) else [value] * 3, dtype=float)


def _transform(values: Any, where: str, z: float = 0.0) -> np.ndarray:
    try:
        return geometry.parse_transform(values, z=z)
    except ValueError as exc:
        raise InvalidInput(f"{where}: {exc}") from None


def parse(raw: Any, job_dir: Path, name: str = "job") -> ParsedJob:
    """Validate a job dict and load its data (images are detected here)."""
    if not isinstance(raw, dict):
        raise InvalidInput(f"{name}: expected a JSON object with transformations, cameras, data")
    blocks_raw = raw.get("data")
    for i, blk in enumerate(blocks_raw if isinstance(blocks_raw, list) else []):
        if not isinstance(blk, dict):
            continue   # the schema check below names it
        kind = blk.get("type")
        if kind is None:
            raise InvalidInput(f"{name}: data[{i}].type: missing block type "
                               f"(one of {', '.join(KNOWN_BLOCKS)})")
        if kind in UNSUPPORTED_BLOCKS:
            raise UnsupportedInput(f"{name}: data[{i}]: {kind!r} blocks are not supported by pixart solve")
        if kind not in KNOWN_BLOCKS:
            raise UnsupportedInput(f"{name}: data[{i}].type: block type {kind!r} is not supported "
                                   f"(choose one of {', '.join(KNOWN_BLOCKS)})")
    job = io.validate(Job, raw, name)
    cams = _cameras(job, name)
    cam_index = {c.name: i for i, c in enumerate(cams)}
    poses, seqs = _transformations(job, name)
    for i, blk in enumerate(job.data):
        if isinstance(blk, TransformationPriorBlock):
            _apply_prior_block(blk, poses, f"{name}: data[{i}]")
    blocks: list[BlockSpec] = []
    files: dict[Path, tuple[list[Any], dict[str, list[tuple[int, int, dict[str, Any]]]]]] = {}
    paths: dict[str, Path | None] = {}
    for i, blk in enumerate(job.data):
        if isinstance(blk, ImagesBlock | IrDataBlock):   # PixartIrDataBlock is an IrDataBlock
            where = f"{name}: data[{i}]"
            if blk.camera not in cam_index:
                raise InvalidInput(f"{where}.camera: unknown camera {blk.camera!r}")
            chain, seq = _chain(blk.transform_chain, poses, seqs, where)
            if isinstance(blk, IrDataBlock):
                block = _ir_block(blk, i, cams, cam_index, job_dir, where, files, paths)
            else:
                block = images_block(blk, i, cam_index[blk.camera], cams, job_dir, where)
            block.chain, block.seq = chain, seq
            blocks.append(block)
    blocks = merge_split_blocks(blocks)
    if not blocks:
        raise InvalidInput(f"{name}: data: no images or ir_data block, nothing to solve")
    loss = job.loss or DEFAULT_LOSS
    return ParsedJob(job, raw, cams, poses, seqs, blocks, loss, job.loss_scale or 3.0,
                     _marks(job, seqs, name))


def _marks(job: Job, seqs: dict[str, SeqSpec], name: str) -> list[MarkSpec]:
    """The job's ``floor_marks``: each on a declared sequence, no press twice, two or more."""
    out: list[MarkSpec] = []
    for i, m in enumerate(job.floor_marks or []):
        where = f"{name}: floor_marks[{i}]"
        if m.sequence not in seqs:
            raise InvalidInput(f"{where}.sequence: unknown sequence transformation {m.sequence!r}")
        if any(o.seq == m.sequence and o.index == m.index for o in out):
            raise InvalidInput(f"{where}: {m.sequence}[{m.index}] is marked twice")
        out.append(MarkSpec(m.sequence, m.index, np.asarray(m.point_m, dtype=float),
                            np.array([m.x_m, m.y_m]), float(m.sigma_m)))
    if len(out) == 1:
        raise InvalidInput(f"{name}: floor_marks: one mark cannot fix a yaw; give two or more")
    return out


def _intrinsics(model: Any, meta: Any, value: list[float], where: str) -> np.ndarray:
    """A camera's intrinsics (``value`` or ``prior_value``) checked: one number per parameter of
    its model, within the model's domain; InvalidInput naming ``where`` otherwise."""
    if len(value) != meta.n_params:
        raise InvalidInput(f"{where}: expected {meta.n_params} numbers for {meta.name} "
                           f"({', '.join(meta.params)}), got {len(value)}")
    try:
        return np.asarray(model.check(value), dtype=float)
    except ValueError as exc:
        raise InvalidInput(f"{where}: {exc}") from None


def _cameras(job: Job, name: str) -> list[CamSpec]:
    out: list[CamSpec] = []
    seen: set[str] = set()
    for i, c in enumerate(job.cameras):
        where = f"{name}: cameras[{i}]"
        if c.name in seen:
            raise InvalidInput(f"{where}.name: duplicate camera {c.name!r}")
        seen.add(c.name)
        try:
            meta = cameras.info(c.type)
        except KeyError as exc:
            raise InvalidInput(f"{where}.type: {exc.args[0]}") from None
        model = cameras.get(c.type)
        values = _intrinsics(model, meta, c.value, f"{where}.value")
        fixed = np.full(meta.n_params, bool(c.constant))
        for p in c.fixed:
            if p not in meta.params:
                raise InvalidInput(f"{where}.fixed: unknown parameter {p!r} for {c.type}, "
                                   f"choose from {', '.join(meta.params)}")
            fixed[meta.params.index(p)] = True
        prior = None
        if c.values_sigma is not None:
            if len(c.values_sigma) != meta.n_params:
                raise InvalidInput(f"{where}.values_sigma: expected {meta.n_params} entries, "
                                   f"got {len(c.values_sigma)}")
            # null or 0: no prior (0 is what a job for visgeom writes, which allows no null)
            prior = np.array([np.nan if s is None or s == 0 else s for s in c.values_sigma], dtype=float)
            if np.any(prior[np.isfinite(prior)] <= 0):
                raise InvalidInput(f"{where}.values_sigma: sigmas must be > 0")
        mean = None if c.prior_value is None else _intrinsics(model, meta, c.prior_value, f"{where}.prior_value")
        out.append(CamSpec(c.name, c.type, values, fixed, prior, c.image_width, c.image_height,
                           c.camera_id, mean))
    return out


def _transformations(job: Job, name: str) -> tuple[dict[str, PoseSpec], dict[str, SeqSpec]]:
    poses: dict[str, PoseSpec] = {}
    seqs: dict[str, SeqSpec] = {}
    for i, t in enumerate(job.transformations):
        where = f"{name}: transformations[{i}]"
        if t.name in poses or t.name in seqs:
            raise InvalidInput(f"{where}.name: duplicate transformation {t.name!r}")
        if t.constant and not t.prior:
            raise InvalidInput(f"{where}: {t.name!r} is constant but has no prior (visgeom needs "
                               "prior: true and a value for a constant transformation)")
        if t.prior and t.value is None:
            raise InvalidInput(f"{where}.value: {t.name!r} has prior: true but no value")
        if t.global_:
            if t.value is not None and t.value and not isinstance(t.value[0], int | float):
                raise InvalidInput(f"{where}.value: a global transformation takes one value")
            T = _transform(t.value, f"{where}.value") if t.value is not None else None
            spec = PoseSpec(t.name, T, t.constant, fmt=len(t.value) if t.value else 6)
            if t.prior_value is not None:
                spec.prior_value_T = _transform(t.prior_value, f"{where}.prior_value")
            lit = t.prior_value if t.prior_value is not None else t.value
            spec.prior_literal = [float(x) for x in lit] if lit else None  # type: ignore[arg-type, union-attr]
            sm, sr = _sigma3(t.prior_sigma_m), _sigma3(t.prior_sigma_rad)
            if sm is not None or sr is not None:
                mean = t.prior_value if t.prior_value is not None else t.value
                if mean is None:
                    raise InvalidInput(f"{where}: prior_sigma_m/prior_sigma_rad need a value")
                spec.prior_T = _transform(mean, f"{where}.prior_value")
                spec.sigma_m = sm if sm is not None else np.full(3, np.inf)
                spec.sigma_rad = sr if sr is not None else np.full(3, np.inf)
            poses[t.name] = spec
        else:
            vals: dict[int, np.ndarray] = {}
            z = t.height_m or 0.0
            if t.value is not None:
                items = t.value if all(v is None or isinstance(v, list) for v in t.value) else None
                if items is None:
                    raise InvalidInput(f"{where}.value: a sequence takes a list of values, one per index")
                unused = set(t.unused or [])
                for k, v in enumerate(items):
                    if v is None or k in unused:   # extension: not solved, initialise from the data
                        if t.constant:
                            raise InvalidInput(f"{where}.value[{k}]: a constant sequence needs every "
                                               "value (null = initialise)")
                        continue
                    vals[k] = _transform(v, f"{where}.value[{k}]", z=z)
            if t.constant and not vals:
                raise InvalidInput(f"{where}: constant sequence {t.name!r} needs its values")
            seqs[t.name] = SeqSpec(t.name, vals, t.constant, t.height_m, prior=bool(t.prior))
    return poses, seqs


def _apply_prior_block(blk: TransformationPriorBlock, poses: dict[str, PoseSpec], where: str) -> None:
    spec = poses.get(blk.transform)
    if spec is None:
        raise InvalidInput(f"{where}.transform: unknown global transformation {blk.transform!r}")
    if spec.T is None:
        raise InvalidInput(f"{where}: {blk.transform!r} needs a value for a transformation_prior")
    if spec.prior_T is not None:
        raise InvalidInput(f"{where}: {blk.transform!r} already has a soft prior (prior_sigma_*)")
    stiff = np.asarray(blk.stiffness, dtype=float)
    if np.any(stiff < 0):
        raise InvalidInput(f"{where}.stiffness: expected numbers >= 0")
    with np.errstate(divide="ignore"):
        sig = np.where(stiff > 0, 1.0 / np.where(stiff > 0, stiff, 1.0), np.inf)
    spec.prior_T = (spec.T if spec.prior_value_T is None else spec.prior_value_T).copy()
    spec.sigma_m, spec.sigma_rad = sig[:3], sig[3:]
    if (blk.weighting or "visgeom") == "visgeom":
        spec.prior_rot_weight = geometry.so3_left_jacobian(prior_rotvec(spec.prior_literal, spec.prior_T))


def prior_rotvec(literal: list[float] | None, T: np.ndarray) -> np.ndarray:
    """The prior's rotation vector as visgeom reads it: the written one for 6 numbers, (0, 0, theta)
    for [x, y, theta], the principal one of the rotation otherwise (quaternion, 3x4 matrix)."""
    if literal is not None and len(literal) == 6:
        return np.asarray(literal[3:], dtype=float)
    if literal is not None and len(literal) == 3:
        return np.array([0.0, 0.0, float(literal[2])])
    return geometry.matrix_to_rotvec(T[:3, :3])


def _chain(links: list[Any], poses: dict[str, PoseSpec], seqs: dict[str, SeqSpec],
           where: str) -> tuple[list[tuple[str, bool, bool]], str]:
    chain: list[tuple[str, bool, bool]] = []
    seq_names: list[str] = []
    for j, link in enumerate(links):
        if link.name in seqs:
            chain.append((link.name, True, link.direct))
            seq_names.append(link.name)
        elif link.name in poses:
            chain.append((link.name, False, link.direct))
        else:
            raise InvalidInput(f"{where}.transform_chain[{j}].name: unknown transformation {link.name!r}")
    if len(seq_names) != 1:
        raise InvalidInput(f"{where}.transform_chain: expected exactly one sequence transformation "
                           f"in the chain, got {len(seq_names)}")
    return chain, seq_names[0]


def board_points(obj: Any, where: str) -> np.ndarray:
    """(N,3) board points of an ir_data object."""
    if not obj.points:
        raise InvalidInput(f"{where}.object.points: the ir_data object needs its board points")
    pts = np.zeros((len(obj.points), 3))
    for k, p in enumerate(obj.points):
        pts[k, : len(p)] = p
    return pts


def merge_split_blocks(blocks: list[BlockSpec]) -> list[BlockSpec]:
    """The ir_data blocks of one camera and chain put back into one, points numbered by their
    ``object.board_index`` (a job written for visgeom splits a camera's views by the set of LEDs
    seen, docs/visgeom.md): the solve sees the same problem as from one block with absent points.
    Merged only when no frame appears twice and each board index has one position."""
    groups: dict[tuple[Any, ...], list[int]] = {}
    for i, b in enumerate(blocks):
        if b.labels and b.labels[0].startswith("press ") and len(b.files) == 1:   # ir_data blocks
            groups.setdefault((b.camera, tuple(b.chain), b.seq), []).append(i)
    drop: set[int] = set()
    for members in groups.values():
        if len(members) < 2:
            continue
        bs = [blocks[i] for i in members]
        frames = np.concatenate([b.frame for b in bs])
        pts_all, X_all = np.concatenate([b.point for b in bs]), np.concatenate([b.X for b in bs])
        _, at, inv = np.unique(pts_all, return_index=True, return_inverse=True)
        ref = X_all[at][inv.ravel()]   # each index's first position; np.allclose(ref, X) per row
        ok = bool(np.all(np.abs(ref - X_all) <= 1e-8 + 1e-5 * np.abs(X_all)))
        order = np.lexsort((pts_all, frames))
        fs, ps = frames[order], pts_all[order]
        if not ok or bool(np.any((fs[1:] == fs[:-1]) & (ps[1:] == ps[:-1]))):
            continue   # a (frame, point) twice: equal neighbours in (frame, point) order
        first = bs[0]
        first.frame = fs
        first.point = ps
        first.X = X_all[order]
        first.uv = np.concatenate([b.uv for b in bs])[order]
        first.sigma = np.concatenate([b.sigma for b in bs])[order]
        first.n_board_points = max(b.n_board_points for b in bs)
        first.labels = max((b.labels for b in bs), key=len)
        first.files = [f for b in bs for f in b.files]
        drop.update(members[1:])
    return [b for i, b in enumerate(blocks) if i not in drop]


def _data_file(path: Path, cams: list[CamSpec],
               files: dict[Path, tuple[list[Any], dict[str, list[tuple[int, int, dict[str, Any]]]]]]
               ) -> tuple[list[Any], dict[str, list[tuple[int, int, dict[str, Any]]]]]:
    """An ir_data file (read and its entries' structure checked once per job, however many blocks
    name it) and its entries by camera name: (frame, position in the frame, entry), file order."""
    if path in files:
        return files[path]
    data = io.read_json(path)
    if not isinstance(data, list):
        raise InvalidInput(f"{path}: expected a JSON array, one entry per frame")
    by_cam: dict[str, list[tuple[int, int, dict[str, Any]]]] = {}
    # frames seen by no camera are empty lists: only the others are walked (any other entry: all)
    frames = (itertools.compress(range(len(data)), data) if set(map(type, data)) <= {list}
              else range(len(data)))
    for f in frames:
        entry = data[f]
        if not isinstance(entry, list):
            raise InvalidInput(f"{path}: [{f}]: expected a list of {{camera, points}}")
        for j, ob in enumerate(entry):
            # a plain dict with a camera name (what a parsed file holds) is taken at once
            if type(ob) is not dict or "points" not in ob or type(c := ob.get("camera")) is not str:
                c = _entry_camera(ob, cams, f"{path}: [{f}][{j}]")
            if c in by_cam:
                by_cam[c].append((f, j, ob))
            else:
                by_cam[c] = [(f, j, ob)]
    files[path] = (data, by_cam)
    return files[path]


def _entry_camera(ob: Any, cams: list[CamSpec], loc: str) -> str:
    """The camera name of a data file's entry ``ob`` at ``loc`` (``path: [f][j]``), checked:
    InvalidInput unless it is ``{camera, points, ...}`` with a camera name or index in range."""
    if not isinstance(ob, dict) or "points" not in ob or "camera" not in ob:
        raise InvalidInput(f"{loc}: expected {{camera, points: [[u, v] | null, ...]}}")
    c = ob["camera"]
    if isinstance(c, bool) or not isinstance(c, str | int):
        raise InvalidInput(f"{loc}.camera: expected a camera name or index")
    if isinstance(c, int):
        if not 0 <= c < len(cams):
            raise InvalidInput(f"{loc}.camera: camera index {c} out of range")
        c = cams[c].name
    return c


def _ir_block(blk: IrDataBlock, index: int, cams: list[CamSpec], cam_index: dict[str, int],
              job_dir: Path, where: str,
              files: dict[Path, tuple[list[Any], dict[str, list[tuple[int, int, dict[str, Any]]]]]]
              | None = None, paths: dict[str, Path | None] | None = None) -> BlockSpec:
    pts = board_points(blk.object, where)
    paths = {} if paths is None else paths
    if blk.data_file not in paths:   # each file name looked up once per job
        paths[blk.data_file] = resolve_path(blk.data_file, job_dir)
    path = paths[blk.data_file]
    if path is None:
        raise InvalidInput(f"{where}.data_file: {blk.data_file}: no such file (looked in {job_dir} "
                           "and the working directory)")
    data, by_cam = _data_file(path, cams, {} if files is None else files)
    cam = cam_index[blk.camera]
    obs = by_cam.get(blk.camera, [])
    fast = _fast_points(obs, len(pts))
    fr, pt, uv, sg = fast if fast is not None else _checked_points(obs, len(pts), path)
    if not len(fr):
        log.warning("%s: camera %s has no points in %s", where, blk.camera, path)
    sga = np.asarray(sg, dtype=float)
    unknown = ~np.isfinite(sga)
    if unknown.any():   # a point without stderr gets the median of the block's known ones (1 px
        known = sga[~unknown]   # when none is known)
        sga[unknown] = float(np.median(known)) if len(known) else 1.0
    if blk.image_width and cams[cam].width is None:
        cams[cam].width, cams[cam].height = blk.image_width, blk.image_height
    pidx = np.asarray(pt, dtype=int)
    X = pts[pidx] if len(pidx) else np.zeros((0, 3))
    n_board = len(pts)
    bidx = (blk.object.model_extra or {}).get("board_index")
    if bidx is not None:   # extension: each point's index in the whole board (a split block)
        if (not isinstance(bidx, list) or len(bidx) != len(pts)
                or not all(isinstance(k, int) and not isinstance(k, bool) and k >= 0 for k in bidx)
                or len(set(bidx)) != len(bidx)):
            raise InvalidInput(f"{where}.object.board_index: expected {len(pts)} distinct indices >= 0")
        pidx = np.asarray(bidx, dtype=int)[pidx] if len(pidx) else pidx
        n_board = max(bidx) + 1
    return BlockSpec(index, cam, [], "", np.asarray(fr, dtype=int), pidx, X,
                     np.asarray(uv, dtype=float).reshape(-1, 2), sga, n_board,
                     list(_press_labels(len(data))), [str(path)])


@functools.lru_cache(maxsize=8)
def _press_labels(n: int) -> tuple[str, ...]:
    """``press 0`` ... ``press n-1``, the labels of an ir_data block's frames (one set per length,
    however many blocks share a data file)."""
    return tuple(f"press {f}" for f in range(n))


def _fast_points(obs: list[tuple[int, int, dict[str, Any]]], n: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """(frames, point indices, pixels (M, 2), stderr or NaN) of a block's observations, checked
    with numpy: None unless every entry is well-formed (``points`` a list of n [u, v] or null, u
    and v numbers within MAX_PIXEL, ``stderr`` null or n numbers in 0..MAX_PIXEL or null where a
    point is given); :func:`_checked_points` then names the first bad place. The same arrays as
    :func:`_checked_points` where both accept."""
    P = [ob["points"] for _, _, ob in obs]
    S = [ob.get("stderr") for _, _, ob in obs]
    if not (all(type(p) is list and len(p) == n for p in P)
            and all(s is None or (type(s) is list and len(s) == n) for s in S)):
        return None
    flat = list(itertools.chain.from_iterable(P))
    keep = [p is not None for p in flat]
    given = list(itertools.compress(flat, keep))
    if not given:
        return (np.zeros(0, dtype=int), np.zeros(0, dtype=int), np.zeros((0, 2)), np.zeros(0))
    if not set(map(type, given)) <= {list}:
        return None
    if not set(map(type, itertools.chain.from_iterable(given))) <= {float, int}:   # no bool
        return None
    try:
        uv = np.array(given, dtype=float).reshape(len(given), -1)
    except (ValueError, OverflowError):   # ragged
        return None
    if uv.shape[1] != 2 or not np.all(np.abs(uv) <= MAX_PIXEL):   # NaN fails too
        return None
    nulls = [None] * n
    sel = list(itertools.compress(itertools.chain.from_iterable(s if s is not None else nulls for s in S),
                                  keep))
    kinds = set(map(type, sel))
    if not kinds <= {float, int, bool, type(None)}:
        return None
    sg = np.array(sel, dtype=float)   # null -> NaN, bool -> 0/1 (as float(True))
    null = np.array([s is None for s in sel], dtype=bool) if type(None) in kinds else np.zeros(len(sel), bool)
    val = sg[~null]
    if not np.all((val >= 0) & (val <= MAX_PIXEL)):   # NaN fails too
        return None
    sg[sg == 0] = np.nan   # 0: unknown (jobs written for visgeom have no null)
    keep_a = np.array(keep, dtype=bool)
    fr = np.repeat(np.array([f for f, _, _ in obs], dtype=int), n)[keep_a]
    pt = np.tile(np.arange(n), len(obs))[keep_a]
    return fr, pt, uv, sg


def _checked_points(obs: list[tuple[int, int, dict[str, Any]]], n: int, path: Path
                    ) -> tuple[list[int], list[int], list[Any], list[float]]:
    """:func:`_fast_points` one point at a time, naming the first bad place (InvalidInput)."""
    fr: list[int] = []
    pt: list[int] = []
    uv: list[Any] = []
    sg: list[float] = []
    for f, j, ob in obs:
        loc = f"{path}: [{f}][{j}]"
        points, stderr = ob["points"], ob.get("stderr")
        if not isinstance(points, list) or len(points) != n:
            raise InvalidInput(f"{loc}.points: expected {n} points, got "
                               f"{len(points) if isinstance(points, list) else type(points).__name__}")
        if stderr is not None and (not isinstance(stderr, list) or len(stderr) != n):
            raise InvalidInput(f"{loc}.stderr: expected {n} entries")
        for k, p in enumerate(points):
            if p is None:
                continue
            if (not isinstance(p, list) or len(p) != 2
                    or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in p)):
                raise InvalidInput(f"{loc}.points[{k}]: expected [u, v] or null")
            if not all(abs(x) <= MAX_PIXEL for x in p):   # also NaN, inf and 1e308
                raise InvalidInput(f"{loc}.points[{k}]: pixel {p} is not a finite image position "
                                   f"(|u|, |v| <= {MAX_PIXEL:.0e} px)")
            s = stderr[k] if stderr is not None else None
            if s is not None and not (isinstance(s, int | float) and 0 <= s <= MAX_PIXEL):
                raise InvalidInput(f"{loc}.stderr[{k}]: expected a number > 0, or 0 or null (unknown)")
            s = s or None   # 0: unknown (jobs written for visgeom have no null)
            fr.append(f)
            pt.append(k)
            uv.append(p)
            sg.append(float(s) if s is not None else np.nan)
    return fr, pt, uv, sg
