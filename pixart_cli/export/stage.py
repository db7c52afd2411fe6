"""``pixart export``: write a calibration where its consumers need it (docs/export_report.md).

``FORMATS`` is the one registry of export formats (name -> metadata, modules loaded lazily, see
:mod:`pixart_cli.export`); :func:`run` writes one format's files into a folder.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pixart_cli import export as exporters
from pixart_cli.errors import RuntimeFailure, UsageError
from pixart_cli.export import FORMATS, FormatInfo

if TYPE_CHECKING:
    from pixart_cli.models.result import Result

__all__ = ["FORMATS", "FormatInfo", "run", "run_with_fits", "run_formats", "fit_reports"]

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
    return run_formats(result, [fmt], out_dir, result_path=result_path)


def run_formats(result: Result, fmts: Sequence[str], out_dir: Path, *,
                result_path: str | Path | None = None
                ) -> tuple[list[Path], list[dict[str, Any]]]:
    """Write ``result`` in every format of ``fmts``: one format into ``out_dir`` itself, several
    into ``out_dir/<format>/``. The folder switches as a whole (:func:`pixart_cli.formats.output.
    replace_dir`): it is built beside the old one and swapped in one rename, so an export killed or
    failing at any moment leaves the old folder or the new one, never a mix; files of the old
    folder that the export does not write are kept. Returns the paths written and the fit reports
    (as :func:`run_with_fits`)."""
    for fmt in fmts:
        if fmt not in FORMATS:
            raise UsageError(f"unknown export format {fmt!r}, choose one of {', '.join(FORMATS)}")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise RuntimeFailure(f"{out_dir}: not a directory")
    from pixart_cli.export import base, canonical
    from pixart_cli.formats import output

    def fill(folder: Path) -> list[Path]:
        paths: list[Path] = []
        for fmt in fmts:
            dest = folder if len(fmts) == 1 else folder / fmt
            try:
                dest.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise RuntimeFailure(f"{out_dir}: cannot create: {exc.strerror or exc}") from None
            if fmt == canonical.EXPORTER.name:
                made = canonical.EXPORTER.export(result, dest, result_path=result_path)
            else:
                made = exporters.get(fmt).export(result, dest)
            log.info("export %s: %d files", fmt, len(made))
            paths += made
        return paths

    with base.collect_fits() as fits:
        written, built = output.replace_dir(out_dir, fill, subfolders=fmts if len(fmts) > 1 else ())
    paths = [out_dir / p.relative_to(built) for p in written]
    return paths, [f.to_dict() for f in fits]


def fit_reports(paths: list[Path]) -> list[dict[str, Any]]:
    """The fit reports among written ``paths`` (the ``*.fit.json`` files), read back as dicts.

    Prefer the reports :func:`run_with_fits` returns (nothing read back); kept for callers that only
    have the paths.
    """
    from pixart_cli import io

    return [io.read_json(p) for p in paths if p.name.endswith(".fit.json")]
