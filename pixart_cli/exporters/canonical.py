"""``json``: the canonical result, ``result.json`` (the same model ``pixart solve`` writes)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING

from pixart_cli import io
from pixart_cli.exporters import base

if TYPE_CHECKING:
    from pixart_cli.models.result import Result

log = logging.getLogger(__name__)


class JSONExporter(base.Exporter):
    """The result itself."""

    name = "json"
    description = "the canonical result.json"

    def export(self, result: Result, out_dir: Path) -> list[Path]:
        path = out_dir / "result.json"
        io.write_model(path, result)
        return [path]


EXPORTER = JSONExporter()
