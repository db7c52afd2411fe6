"""The common base of the export formats and the helpers they share.

Every exporter writes one file per camera, named after the camera (plus any rig-wide file), through
:mod:`pixart_cli.io` (atomic writes), and returns the paths it wrote. Intrinsics a consumer cannot
represent are converted by fitting (:mod:`pixart_cli.cameras.fit`); the fit's figures go to
``<camera>.fit.json`` beside the output.

Poses: ``ResultCamera.T_ref_cam`` (4, 4) maps camera-frame points into the reference frame, metres
(docs/conventions.md); ``T_cam_ref`` is its inverse, what ``cv2.solvePnP`` returns as (R, T).
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import re
from abc import ABC, abstractmethod
from collections.abc import Iterator
from contextvars import ContextVar
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pixart_cli import __version__, geometry, io
from pixart_cli.cameras.fit import FISHEYE_SOURCE, FitReport, exact_values, fit
from pixart_cli.errors import InvalidInput, RuntimeFailure, UnsupportedInput
from pixart_cli.models.result import image_size  # exporters call base.image_size

if TYPE_CHECKING:
    from pixart_cli.models.result import Result, ResultCamera

log = logging.getLogger(__name__)


_FIT_SINK: ContextVar[list[FitReport] | None] = ContextVar("pixart_fit_sink", default=None)


@contextlib.contextmanager
def collect_fits() -> Iterator[list[FitReport]]:
    """Collect the fit reports :func:`intrinsics_as` makes inside the block, in writing order
    (the same figures as the ``*.fit.json`` files, so nothing has to be read back)."""
    sink: list[FitReport] = []
    token = _FIT_SINK.set(sink)
    try:
        yield sink
    finally:
        _FIT_SINK.reset(token)


class Exporter(ABC):
    """One export format. Every format's ``export`` first refuses (InvalidInput, exit 3) a result
    whose cameras would write the same file (:func:`check_camera_files`): nothing is overwritten."""

    name: str
    description: str

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        inner = cls.__dict__.get("export")
        if inner is None or getattr(inner, "_checks_cameras", False):
            return

        @functools.wraps(inner)
        def export(self: Exporter, result: Result, out_dir: Path, *args: Any, **kw: Any) -> list[Path]:
            check_camera_files(result)
            paths: list[Path] = inner(self, result, out_dir, *args, **kw)
            return paths

        export._checks_cameras = True  # type: ignore[attr-defined]
        cls.export = export  # type: ignore[method-assign]

    @abstractmethod
    def export(self, result: Result, out_dir: Path) -> list[Path]:
        """Write this format's files for ``result`` into ``out_dir``; return the paths written."""


def check_camera_files(result: Result) -> None:
    """InvalidInput naming the cameras when two would be written to the same file: the same name,
    names that are one file name once made safe (``cam/00`` and ``cam_00``), or the same
    camera_id (pixart-ros names its files by id). Result validation refuses equal names and ids
    already; this also covers a result built in memory."""
    for what, key in (("file name", lambda c: file_stem(c.name)), ("camera_id", lambda c: c.camera_id)):
        first: dict[Any, str] = {}
        for cam in result.cameras:
            k = key(cam)
            if k is None:
                continue
            if k in first:
                raise InvalidInput(f"result: cameras {first[k]!r} and {cam.name!r} have the same {what} "
                                   f"{k!r}: their exported files would overwrite each other; rename one "
                                   f"(nothing exported)")
            first[k] = cam.name


def file_stem(name: str) -> str:
    """A camera name made safe as a file name (anything but letters, digits, ``-_.`` -> ``_``)."""
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", name).strip(".")
    return stem or "camera"


def T_ref_cam(cam: ResultCamera) -> np.ndarray:
    """(4, 4) camera-to-reference transform."""
    return np.asarray(cam.T_ref_cam, dtype=float)


def T_cam_ref(cam: ResultCamera) -> np.ndarray:
    """(4, 4) reference-to-camera transform (the inverse of ``T_ref_cam``)."""
    return geometry.invert(T_ref_cam(cam))


def quaternion_xyzw(R: np.ndarray) -> list[float]:
    """Unit quaternion [qx, qy, qz, qw] of rotation ``R`` (3, 3), with qw >= 0.

    ``R`` is first made exactly orthonormal (removes rounding from stored matrices).
    """
    q = geometry.matrix_to_quat(geometry.orthonormalize(R))
    return [float(x) for x in q]


def rotation_vector(R: np.ndarray) -> list[float]:
    """Rotation vector (axis * angle, rad, |r| <= pi) of ``R`` (3, 3), made orthonormal first."""
    return [float(x) for x in geometry.matrix_to_rotvec(geometry.orthonormalize(R))]


def header(result: Result, fmt: str) -> list[str]:
    """Comment lines (without the comment marker) naming the tool, format and source."""
    lines = [f"written by pixart_cli {__version__} (pixart export --format {fmt})",
             f"reference frame: {result.reference_frame}",
             f"verdict: {result.verdict.status}"
             + (f" ({result.verdict.reason})" if result.verdict.reason else "")]
    if result.provenance.created_utc:
        lines.append(f"calibrated: {result.provenance.created_utc}")
    return lines


def intrinsics_as(result: Result, cam: ResultCamera, target: str, out_dir: Path,
                  written: list[Path], stem: str | None = None
                  ) -> tuple[list[float], FitReport | None]:
    """The camera's intrinsics in model ``target``: exact when representable, else fitted.

    A fit writes ``<stem>.fit.json`` (stem: the camera's file stem by default) into ``out_dir``
    (appended to ``written``). Raises RuntimeFailure when the fit has no valid point (never writes a silently truncated model).
    """
    exact = exact_values(cam.model, list(cam.values), target)
    if exact is not None:
        return exact, None
    width, height = image_size(result, cam)
    try:
        report = fit(cam.name, cam.model, list(cam.values), target, width, height)
    except KeyError as exc:  # a model name the registry does not know
        raise UnsupportedInput(f"result: camera {cam.name}: {exc.args[0]}") from None
    except ValueError as exc:  # values the model rejects
        raise InvalidInput(f"result: camera {cam.name}: {exc}") from None
    if not (math.isfinite(report.rms_px) and math.isfinite(report.max_px)):
        raise RuntimeFailure(
            f"camera {cam.name}: cannot convert {cam.model} to {target}: {report.message}")
    if not report.success:
        log.warning("camera %s: %s fit to %s did not converge cleanly: %s (worst %.3g px)",
                    cam.name, target, cam.model, report.message, report.max_px)
    path = out_dir / f"{stem or file_stem(cam.name)}.fit.json"
    io.write_json(path, report.to_dict())
    written.append(path)
    sink = _FIT_SINK.get()
    if sink is not None:
        sink.append(report)
    return report.target_values, report


def fit_comment(report: FitReport | None, cam: ResultCamera, target: str,
                stem: str | None = None) -> str:
    """One line saying whether the intrinsics are exact or fitted (and how well)."""
    if report is None:
        return f"intrinsics: exact ({cam.model} represented as {target})"
    return (f"intrinsics: {target} FITTED to the calibrated {cam.model} model over the image: "
            f"rms {report.rms_px:.3g} px, worst {report.max_px:.3g} px "
            f"(see {stem or file_stem(cam.name)}.fit.json)")


def fisheye_values(cam: ResultCamera) -> list[float] | None:
    """``[fx, fy, cx, cy, k1, k2, k3, k4]`` of a kb camera (exact, no fit), else None."""
    if cam.model != FISHEYE_SOURCE:
        return None
    values = [float(x) for x in cam.values]
    if len(values) != 8:
        raise InvalidInput(f"result: camera {cam.name}: kb needs 8 values, got {len(values)}")
    return values


def fmt_float(x: float) -> str:
    """Shortest round-tripping text of a float (YAML / XML)."""
    return repr(float(x))


def yaml_list(values: Any) -> str:
    """A flow-style YAML list of floats, full precision."""
    return "[" + ", ".join(fmt_float(v) for v in values) + "]"
