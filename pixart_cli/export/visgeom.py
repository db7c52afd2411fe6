"""``visgeom``: the job with every value replaced by the solved one, ``job.json``.

It re-solves from the result and serves as the next night's starting point. The solve stage writes
that job into ``result.job`` (every value replaced by the solved one, prior means kept in
``prior_value``); this exporter writes it out.

Data files the job names (``data_file``, relative paths) are copied beside ``job.json`` when they are
found beside the job the result was solved from (``provenance.inputs``), so the folder re-solves as
it is; otherwise a warning names them. The paths come from the result, so they are not trusted: a
``data_file`` must be a relative path inside the job's folder; it is taken from an input listed
under that name only when its content has the SHA-256 the result recorded (the file the solve
read), or from beside an input that is the job (a regular JSON file, size-capped, whose data blocks
name that ``data_file``) through :func:`pixart_cli.io.referenced_file` (inside the job's folder, no
symlink out, regular file, size cap). A ``data_file`` that is absolute or leaves the folder, or one found there
that is a symlink out, a device or too large, is invalid input (exit 3, nothing written).

The job and its data files are written so that the real visgeom loads and solves them
(:func:`pixart_cli.formats.visgeom.for_visgeom`, docs/visgeom.md); ``pixart job`` writes its jobs the same way.
"""

from __future__ import annotations

import copy
import logging
import os
import stat as stat_mod
from pathlib import Path
from typing import TYPE_CHECKING

from pixart_cli import io
from pixart_cli.errors import InvalidInput, PixartError, UnsupportedInput
from pixart_cli.export import base
from pixart_cli.formats.visgeom import for_visgeom, init_corners

__all__ = ["EXPORTER", "VisgeomExporter", "for_visgeom", "init_corners"]

if TYPE_CHECKING:
    from pixart_cli.models.result import Result

log = logging.getLogger(__name__)


class VisgeomExporter(base.Exporter):
    """The solved job as job.json."""

    name = "visgeom"
    description = "the visgeom job with the solved values"

    def export(self, result: Result, out_dir: Path) -> list[Path]:
        if result.job is None:
            raise UnsupportedInput("result: job: null, the result carries no job to export")
        job = copy.deepcopy(result.job)   # the solve stage stores the solved job there
        names = sorted({b["data_file"] for b in job.get("data", [])
                        if isinstance(b, dict) and isinstance(b.get("data_file"), str)})
        found: dict[str, Path] = {}
        missing = []
        for name in names:
            _check_name(name)
            source = _find_data_file(result, name)
            if source is None:
                missing.append(name)
            else:
                found[name] = source
        try:
            job, files = for_visgeom(job, lambda n: io.read_json(found[n]) if n in found else None)
        except ValueError as exc:
            raise UnsupportedInput(f"result: job: {exc}") from None
        path = out_dir / "job.json"
        io.write_json(path, job)
        written = [path]
        for name, content in files.items():
            target = out_dir / name
            io.write_json(target, content)
            written.append(target)
        if missing:
            log.warning("%s names data files not found beside the solved job (copy them beside it "
                        "to re-solve; their blocks are as solved, not checked for visgeom): %s",
                        path, ", ".join(missing))
        return written


def _check_name(name: str) -> None:
    """A data file is named relative to its job, inside the job's folder: InvalidInput otherwise."""
    if not name or "\x00" in name or Path(name).is_absolute() or ".." in Path(name).parts:
        raise InvalidInput(f"result: job: data_file {name!r}: expected a path inside the job's folder "
                           f"(relative, no '..'); nothing exported")


def _names_data_file(path: Path, name: str) -> bool:
    """True when ``path`` is a regular JSON file of at most io.MAX_REFERENCED_BYTES whose
    ``data`` blocks name ``name``: the job a result was solved from, not just any file."""
    if not _regular(path):
        return False
    try:
        job = io.read_json(path)
    except (PixartError, OSError, ValueError):
        return False
    data = job.get("data") if isinstance(job, dict) else None
    return isinstance(data, list) and any(isinstance(b, dict) and b.get("data_file") == name for b in data)


def _regular(path: Path) -> bool:
    """A regular file of at most io.MAX_REFERENCED_BYTES (not a device, FIFO or folder)."""
    try:
        st = path.stat()
    except (OSError, ValueError):
        return False
    return stat_mod.S_ISREG(st.st_mode) and st.st_size <= io.MAX_REFERENCED_BYTES


def _find_data_file(result: Result, name: str) -> Path | None:
    """``name`` as the solve read it: an input listed under that name whose content still has the
    SHA-256 the result recorded (the very file, whatever its folder), or the file beside the job
    the result was solved from (an input that is such a job, :func:`_names_data_file`), opened
    through io.referenced_file. None when neither is there."""
    inputs = [i for i in result.provenance.inputs if i.path not in ("-", "<stdin>") and "\x00" not in i.path]
    parts = Path(name).parts
    for inp in inputs:
        path = Path(inp.path)
        if (inp.sha256 and path.parts[-len(parts):] == parts and _regular(path)
                and io.sha256_file(path) == inp.sha256):
            return path
    for inp in inputs:
        job_path = Path(inp.path)
        if not _names_data_file(job_path, name):
            continue
        folder = job_path.parent
        if not os.path.lexists(folder / name):
            continue
        return io.referenced_file(name, folder, f"result: job: data_file (beside {inp.path})")
    return None


EXPORTER = VisgeomExporter()
