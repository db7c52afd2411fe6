"""``visgeom``: the job with every value replaced by the solved one, ``job.json``.

It re-solves from the result and serves as the next night's starting point. The solve stage writes
that job into ``result.job`` (every value replaced by the solved one, prior means kept in
``prior_value``); this exporter writes it out.

Data files the job names (``data_file``, relative paths) are copied beside ``job.json`` when they are
found beside the job the result was solved from (``provenance.inputs``), so the folder re-solves as
it is; otherwise a warning names them.
"""

from __future__ import annotations

import copy
import logging
from pathlib import Path
from typing import TYPE_CHECKING

from pixart_cli import io
from pixart_cli.errors import UnsupportedInput
from pixart_cli.export import base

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
