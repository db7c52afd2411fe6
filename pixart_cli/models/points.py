"""Localised LEDs, ``points.json``: the output of ``pixart localize`` (filled in by that stage)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from pixart_cli.models.base import InputFile, Provenance, Strict


class LocalizedPoint(Strict):
    """One LED position in the reference frame."""

    t_s: float = Field(description="time, Unix s")
    xyz_m: list[float] = Field(min_length=3, max_length=3, description="position in the reference frame, m")
    cameras: list[str] = Field(description="cameras that saw it")
    method: Literal["plane", "triangulated"] = Field(description="how it was found")
    spread_mm: float | None = Field(
        None, description="how far apart the cameras put it, mm (>= 2 cameras): the largest "
        "closest-approach distance between two cameras' rays (independent of the LED's height)")
    plane_spread_mm: float | None = Field(
        None, description="largest distance between two cameras' intersections with the plane "
        "z = height_m, mm (>= 2 cameras; only meaningful for an LED at that height)")
    plane_xyz_m: dict[str, list[float]] | None = Field(
        None, description="camera -> its ray's intersection with the plane z = height_m, m "
        "(>= 2 cameras)")
    t_end_s: float | None = Field(None, description="end of the blink, Unix s (blinks input)")
    sigma_mm: float | None = Field(
        None, description="plane points: predicted RMS horizontal error, mm, from the calibration's "
        "covariance relative to the floor frame (x, y, yaw alignment removed) plus one blink's pixel "
        "noise (docs/plan.md); null without a covariance in the calibration")


class Points(Strict):
    """``points.json``."""

    schema_version: Literal["pixart.points/1"] = Field(description="format and major version")
    height_m: float | None = Field(None, description="plane height used for single-camera points")
    points: list[LocalizedPoint] = Field(description="localised LEDs")
    summary: dict[str, Any] = Field(
        default_factory=dict,
        description="agreement statistics: n_points, n_plane, n_triangulated, spread_mm and "
        "plane_spread_mm {n, median, p95, max, mean}, pairs {camA-camB: {n, median_mm, p95_mm, "
        "max_mm}}, cameras {name: {points, shared}}, dropped {reason: count}")
    source: InputFile | None = Field(None, description="the capture or blinks file read")
    calib: InputFile | None = Field(None, description="the calibration used")
    kind: Literal["capture", "blinks"] | None = Field(None, description="kind of input")
    provenance: Provenance | None = Field(None, description="tool version, command line")


ARTIFACTS = [("points.v1", Points)]
