"""The one registry of export formats.

``FORMATS`` maps a format name to light metadata (module, description) so the CLI can list the
choices without importing numpy or cv2; :func:`get` imports the implementing module lazily and
returns its :class:`~pixart_cli.export.base.Exporter`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pixart_cli.export.base import Exporter


@dataclass(frozen=True)
class FormatInfo:
    """One export format: its name, implementing module and a one-line description."""

    name: str
    module: str
    description: str


FORMATS: dict[str, FormatInfo] = {
    info.name: info
    for info in (
        FormatInfo("opencv", "pixart_cli.export.opencv",
                   "cv2.FileStorage YAML per camera: camera matrix, k1 k2 p1 p2 k3 (kb: fisheye k1..k4), R, T (solvePnP's)"),
        FormatInfo("ros", "pixart_cli.export.ros",
                   "ROS camera_info YAML per camera (plumb_bob; kb: equidistant) + static_transform_publisher launch "
                   "file and transforms YAML"),
        FormatInfo("pixart-ros", "pixart_cli.export.pixart_ros",
                   "the pixart ROS package's calib/NN.yaml per camera, with the full pose"),
        FormatInfo("visgeom", "pixart_cli.export.visgeom",
                   "the visgeom job with every value replaced by the solved one"),
        FormatInfo("json", "pixart_cli.export.canonical", "the canonical result.json"),
    )
}


def names() -> list[str]:
    """Format names in registry order."""
    return list(FORMATS)


def get(name: str) -> Exporter:
    """The exporter of format ``name`` (its module is imported on first use).

    Raises KeyError with the list of choices for an unknown name.
    """
    try:
        meta = FORMATS[name]
    except KeyError:
        raise KeyError(f"unknown export format {name!r}, choose one of {', '.join(FORMATS)}") from None
    module = importlib.import_module(meta.module)
    exporter: Exporter = module.EXPORTER
    return exporter
