"""The parsed job: plain dataclasses of arrays that every part of the solve stage shares
(:mod:`.jobio` fills them, :mod:`.images` adds image blocks, :mod:`.build` turns them into a Problem).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pixart_cli.models.job import Job


@dataclass
class CamSpec:
    """One camera: model, values (P,), fixed mask (P,), optional prior sigma (P,) (nan = none)."""

    name: str
    model: str
    values: np.ndarray
    fixed: np.ndarray
    prior_sigma: np.ndarray | None
    width: int | None = None
    height: int | None = None
    camera_id: int | None = None
    prior_mean: np.ndarray | None = None   # the prior's mean when not ``values`` (P,)


@dataclass
class PoseSpec:
    """A global transformation: initial T (4,4) or None, constant, soft prior (T, sigma_m, sigma_rad)."""

    name: str
    T: np.ndarray | None
    constant: bool
    prior_T: np.ndarray | None = None
    sigma_m: np.ndarray | None = None
    sigma_rad: np.ndarray | None = None
    fmt: int = 6
    prior_value_T: np.ndarray | None = None   # ``prior_value``: the mean of any soft prior
    prior_literal: list[float] | None = None  # the prior mean as written (prior_value or value)
    prior_rot_weight: np.ndarray | None = None  # (3,3) visgeom's weighting (transformation_prior)


@dataclass
class SeqSpec:
    """A sequence transformation: initial values per index (dict index -> (4,4)), constant, height."""

    name: str
    values: dict[int, np.ndarray]
    constant: bool
    height_m: float | None = None
    fmt: int = 6
    prior: bool = False   # true: ``values`` are initial values (``null`` indices are initialised)


@dataclass
class BlockSpec:
    """One observation block. ``chain`` [(name, is_seq, direct)]; arrays (M,) / (M,3) / (M,2)."""

    index: int
    camera: int
    chain: list[tuple[str, bool, bool]]
    seq: str
    frame: np.ndarray
    point: np.ndarray
    X: np.ndarray
    uv: np.ndarray
    sigma: np.ndarray
    n_board_points: int
    labels: list[str] = field(default_factory=list)   # per frame index: image name or press
    files: list[str] = field(default_factory=list)    # files read for this block (provenance)


@dataclass
class MarkSpec:
    """A press on a marked floor point (the job's ``floor_marks``): sequence ``seq`` index ``index``
    has its board point ``point`` (3,) at ``xy`` (2,) of the reference frame, to ``sigma_m``."""

    seq: str
    index: int
    point: np.ndarray
    xy: np.ndarray
    sigma_m: float


@dataclass
class ParsedJob:
    """The job as arrays."""

    job: Job
    raw: dict[str, Any]
    cams: list[CamSpec]
    poses: dict[str, PoseSpec]
    seqs: dict[str, SeqSpec]
    blocks: list[BlockSpec]
    loss: str
    loss_scale: float
    marks: list[MarkSpec] = field(default_factory=list)   # presses on marked floor points


def resolve_path(rel: str, job_dir: Path) -> Path | None:
    """A path from a job, tried in the job folder first, then the cwd, and only inside them
    (io.referenced_file: no way out by ``..``, an absolute path or a symlink; regular files only;
    size cap). None when in neither; InvalidInput when it exists but is not allowed."""
    from pixart_cli import io
    from pixart_cli.errors import InvalidInput

    p = Path(rel)
    outside = False
    for base in (job_dir, Path.cwd()):
        root = base.resolve()
        cand = p if p.is_absolute() else root / p
        if not cand.exists():
            continue
        try:
            inside = cand.resolve().relative_to(root)
        except (OSError, ValueError, RuntimeError):
            outside = True
            continue
        return io.referenced_file(str(inside), root, f"job: {rel}")
    if outside:
        raise InvalidInput(f"job: {rel}: outside the job's folder ({job_dir}) and the working "
                           "directory; copy it beside the job")
    return None
