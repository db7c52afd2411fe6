"""``visgeom``: the job with every value replaced by the solved one, ``job.json``.

It re-solves from the result and serves as the next night's starting point. The replacement is
``pixart_cli.stages.solve.solved_job(result)`` (owned by the solve stage); only when that function
does not exist does this module fall back to its own: on ``result.job``, each camera's ``value``
becomes the solved intrinsics and each camera pose transformation (named ``T_ref_<camera>`` or the
camera's name) gets the solved ``T_ref_cam`` as ``[tx, ty, tz, rx, ry, rz]``.

Data files the job names (``data_file``, relative paths) are copied beside ``job.json`` when they are
found beside the job the result was solved from (``provenance.inputs``), so the folder re-solves as
it is; otherwise a warning names them.
"""

from __future__ import annotations

import copy
import importlib
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pixart_cli import io
from pixart_cli.errors import UnsupportedInput
from pixart_cli.exporters import base

if TYPE_CHECKING:
    from pixart_cli.models.result import Result

log = logging.getLogger(__name__)


def _solved_job_fn() -> Any:
    try:
        module = importlib.import_module("pixart_cli.stages.solve")
    except ImportError:
        return None
    return getattr(module, "solved_job", None)


def fallback_solved_job(result: Result) -> dict[str, Any]:
    """``result.job`` with the solved intrinsics and camera poses (used when solve has no solved_job)."""
    if result.job is None:
        raise UnsupportedInput("result: job: null, the result carries no job to export")
    job = copy.deepcopy(result.job)
    by_name = {c.name: c for c in result.cameras}
    for jc in job.get("cameras", []):
        cam = by_name.get(jc.get("name"))
        if cam is not None:
            jc["value"] = [float(v) for v in cam.values]
    poses = {f"T_ref_{c.name}": c for c in result.cameras} | by_name
    for tr in job.get("transformations", []):
        cam = poses.get(tr.get("name"))
        if cam is not None and tr.get("global", True):
            T = base.T_ref_cam(cam)
            tr["value"] = [float(x) for x in T[:3, 3]] + base.rotation_vector(T[:3, :3])
    return job


class VisgeomExporter(base.Exporter):
    """The solved job as job.json."""

    name = "visgeom"
    description = "the visgeom job with the solved values"

    def export(self, result: Result, out_dir: Path) -> list[Path]:
        fn = _solved_job_fn()
        if fn is not None:
            if result.job is None:
                raise UnsupportedInput("result: job: null, the result carries no job to export")
            job = fn(result)
        else:
            log.info("pixart_cli.stages.solve.solved_job not available: using the export fallback")
            job = fallback_solved_job(result)
        path = out_dir / "job.json"
        io.write_json(path, job)
        written = [path]
        names = sorted({b["data_file"] for b in job.get("data", [])
                        if isinstance(b, dict) and isinstance(b.get("data_file"), str)})
        missing = []
        for name in names:
            source = _find_data_file(result, name)
            if source is None or Path(name).is_absolute() or ".." in Path(name).parts:
                missing.append(name)
                continue
            target = out_dir / name
            if source.resolve() != target.resolve():
                io.write_bytes_atomic(target, source.read_bytes())
            written.append(target)
        if missing:
            log.warning("%s names data files not found beside the solved job (copy them beside it "
                        "to re-solve): %s", path, ", ".join(missing))
        return written


def _find_data_file(result: Result, name: str) -> Path | None:
    """``name`` beside one of the result's input files, if it exists there."""
    for inp in result.provenance.inputs:
        if inp.path in ("-", "<stdin>"):
            continue
        candidate = Path(inp.path).parent / name
        if candidate.is_file():
            return candidate
    return None


EXPORTER = VisgeomExporter()
