"""The one registry of camera (lens) models.

``MODELS`` holds light metadata only (parameter names, module), so file validation and the CLI can
use it without importing numpy. :func:`get` imports the implementing module lazily and returns the
model object (a :class:`pixart_cli.cameras.base.CameraModel`).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pixart_cli.cameras.base import CameraModel


@dataclass(frozen=True)
class ModelInfo:
    """Metadata of one lens model: its name, ordered parameter names and implementing module."""

    name: str
    params: tuple[str, ...]
    module: str
    description: str
    visgeom: bool = False

    @property
    def n_params(self) -> int:
        return len(self.params)


MODELS: dict[str, ModelInfo] = {
    info.name: info
    for info in (
        ModelInfo("eucm", ("alpha", "beta", "fu", "fv", "u0", "v0"), "pixart_cli.cameras.eucm",
                  "enhanced unified camera model (visgeom order)", visgeom=True),
        ModelInfo("ucm", ("xi", "fu", "fv", "u0", "v0"), "pixart_cli.cameras.ucm",
                  "unified camera model (visgeom order)", visgeom=True),
        ModelInfo("mei", ("xi", "k1", "k2", "k3", "k4", "k5", "fu", "fv", "u0", "v0"),
                  "pixart_cli.cameras.mei",
                  "Mei's unified model with radial k1..k3 and tangential k4, k5 (visgeom order)",
                  visgeom=True),
        ModelInfo("pinhole", ("fx", "fy", "cx", "cy"), "pixart_cli.cameras.pinhole",
                  "ideal pinhole, no distortion"),
        ModelInfo("radtan", ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"),
                  "pixart_cli.cameras.radtan", "pinhole with OpenCV's radial-tangential distortion"),
        ModelInfo("kb", ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"), "pixart_cli.cameras.kb",
                  "Kannala-Brandt, as cv2.fisheye"),
        ModelInfo("ds", ("fx", "fy", "cx", "cy", "xi", "alpha"), "pixart_cli.cameras.ds",
                  "double sphere (Usenko et al.)"),
    )
}


def info(name: str) -> ModelInfo:
    """Metadata of a model; raises KeyError with the list of choices for an unknown name."""
    try:
        return MODELS[name]
    except KeyError:
        raise KeyError(
            f"unknown camera model {name!r}, choose one of {', '.join(sorted(MODELS))}"
        ) from None


def get(name: str) -> CameraModel:
    """The model object for ``name`` (its module is imported on first use)."""
    meta = info(name)
    module = importlib.import_module(meta.module)
    model: CameraModel = module.MODEL
    return model
