"""Localised LEDs, ``points.json``: the output of ``pixart localize`` (filled in by that stage)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from pixart_cli.models.base import Strict


class LocalizedPoint(Strict):
    """One LED position in the reference frame."""

    t_s: float = Field(description="time, Unix s")
    xyz_m: list[float] = Field(min_length=3, max_length=3, description="position in the reference frame, m")
    cameras: list[str] = Field(description="cameras that saw it")
    method: Literal["plane", "triangulated"] = Field(description="how it was found")
    spread_mm: float | None = Field(None, description="how far apart the cameras put it, mm (>= 2 cameras)")


class Points(Strict):
    """``points.json``."""

    schema_version: Literal["pixart.points/1"] = Field(description="format and major version")
    height_m: float | None = Field(None, description="plane height used for single-camera points")
    points: list[LocalizedPoint] = Field(description="localised LEDs")
    summary: dict[str, Any] = Field(default_factory=dict, description="agreement statistics")


ARTIFACTS = [("points.v1", Points)]
