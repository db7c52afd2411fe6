"""``visgeom``: the job with every value replaced by the solved one, ``job.json``.

It re-solves from the result and serves as the next night's starting point. The solve stage writes
that job into ``result.job`` (every value replaced by the solved one, prior means kept in
``prior_value``); this exporter writes it out.

Data files the job names (``data_file``, relative paths) are copied beside ``job.json`` when they are
found beside the job the result was solved from (``provenance.inputs``), so the folder re-solves as
it is; otherwise a warning names them.

The job and its data files are written so that the real visgeom loads and solves them
(:func:`pixart_cli.formats.visgeom.for_visgeom`, docs/visgeom.md); ``pixart job`` writes its jobs the same way.
"""

from __future__ import annotations

import copy
import logging
from pathlib import Path
from typing import TYPE_CHECKING

from pixart_cli import io
from pixart_cli.errors import UnsupportedInput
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
            source = _find_data_file(result, name)
            if source is None or Path(name).is_absolute() or ".." in Path(name).parts:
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
