"""``json``: the canonical result, ``result.json`` (the same model ``pixart solve`` writes).

When the result keeps its residual table in a sidecar file (``residuals_file``, written by ``pixart
solve`` beside the result) and the exporter is told where the result was read from, the sidecar is
copied beside the exported ``result.json`` so the copy stays complete.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING

from pixart_cli import io
from pixart_cli.export import base

if TYPE_CHECKING:
    from pixart_cli.models.result import Result

log = logging.getLogger(__name__)


def copy_residuals(result: Result, result_path: str | Path | None, out_dir: Path) -> Path | None:
    """Copy the result's residuals sidecar from beside ``result_path`` into ``out_dir``.

    Returns the path written, or None when there is nothing to copy: no ``residuals_file``, no
    (or a stdin, ``-``) ``result_path``, or no such file beside it (logged at debug level).
    """
    if not result.residuals_file or result_path is None or str(result_path) == io.STDIO:
        return None
    side = Path(result_path).parent / result.residuals_file
    if not side.is_file():
        log.debug("%s: residuals file %s not found, not copied", result_path, side)
        return None
    dest = out_dir / result.residuals_file
    io.write_bytes_atomic(dest, side.read_bytes())
    return dest


class JSONExporter(base.Exporter):
    """The result itself (and its residuals sidecar, see :func:`copy_residuals`)."""

    name = "json"
    description = "the canonical result.json"

    def export(self, result: Result, out_dir: Path, *,
               result_path: str | Path | None = None) -> list[Path]:
        """Write ``out_dir/result.json``; with ``result_path`` (where ``result`` was read from)
        also the residuals sidecar beside it. Returns the paths written."""
        path = out_dir / "result.json"
        io.write_model(path, result)
        written = [path]
        side = copy_residuals(result, result_path, out_dir)
        if side is not None:
            written.append(side)
        return written


EXPORTER = JSONExporter()
