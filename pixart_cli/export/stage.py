"""``pixart export``: write a calibration where its consumers need it (docs/export_report.md).

``FORMATS`` is the one registry of export formats (name -> metadata, modules loaded lazily, see
:mod:`pixart_cli.export`); :func:`run` writes one format's files into a folder.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pixart_cli import export as exporters
from pixart_cli.errors import RuntimeFailure, UsageError
from pixart_cli.export import FORMATS, FormatInfo

if TYPE_CHECKING:
    from pixart_cli.models.result import Result

__all__ = ["FORMATS", "FormatInfo", "run", "run_with_fits", "fit_reports"]

log = logging.getLogger(__name__)


def run(result: Result, fmt: str, out_dir: Path, *,
        result_path: str | Path | None = None) -> list[Path]:
    """Write ``result`` in format ``fmt`` into ``out_dir`` (created if needed).

    One file per camera named after the camera (``pixart-ros``: after its id, ``00.yaml``), any
    rig-wide file, and ``<camera>.fit.json`` for each camera whose model had to be fitted to the
    consumer's. ``result_path``: where ``result`` was read from (``-``: stdin); the ``json`` format
    then also copies the result's residuals sidecar (``residuals_file``) from beside it. Returns the
    paths written, in writing order. Unknown format -> UsageError.
    """
    return run_with_fits(result, fmt, out_dir, result_path=result_path)[0]


def run_with_fits(result: Result, fmt: str, out_dir: Path, *,
                  result_path: str | Path | None = None
                  ) -> tuple[list[Path], list[dict[str, Any]]]:
    """:func:`run`, also returning the fit reports made (the contents of the ``*.fit.json``
    files written, as dicts, in writing order; empty when every camera's intrinsics are exact)."""
    if fmt not in FORMATS:
        raise UsageError(f"unknown export format {fmt!r}, choose one of {', '.join(FORMATS)}")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise RuntimeFailure(f"{out_dir}: not a directory")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RuntimeFailure(f"{out_dir}: cannot create: {exc.strerror or exc}") from None
    from pixart_cli.export import base, canonical

    with base.collect_fits() as fits:
        if fmt == canonical.EXPORTER.name:
            paths = canonical.EXPORTER.export(result, out_dir, result_path=result_path)
        else:
            paths = exporters.get(fmt).export(result, out_dir)
    log.info("export %s: %d files in %s", fmt, len(paths), out_dir)
    return paths, [f.to_dict() for f in fits]


def fit_reports(paths: list[Path]) -> list[dict[str, Any]]:
    """The fit reports among written ``paths`` (the ``*.fit.json`` files), read back as dicts.

    Prefer the reports :func:`run_with_fits` returns (nothing read back); kept for callers that only
    have the paths.
    """
    from pixart_cli import io

    return [io.read_json(p) for p in paths if p.name.endswith(".fit.json")]
