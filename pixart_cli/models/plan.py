"""The press plan, ``plan.json``: the output of ``pixart plan`` (docs/plan.md)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from pixart_cli.models.base import Provenance, Strict


class PlanTarget(Strict):
    """What the plan minimises."""

    kind: Literal["localisation_p95_mm", "focal_sigma", "worst_camera_height"] = Field(
        description="localisation_p95_mm: p95 over the seen floor of the single-camera localisation "
        "sigma (calibration part, floor frame) at the heights, worst height, mm; focal_sigma: the "
        "focal-length sigma of 'camera' (RMS of its two focal parameters), px; worst_camera_height: "
        "the largest sigma of a camera's height, mm")
    camera: str | None = Field(None, description="focal_sigma: the camera")
    units: str = Field("mm", description="units of the target's figures (predicted.target_*)")
    heights_m: list[float] = Field(min_length=1, description="LED heights the robots carry, m "
                                   "(the localisation figures before_mm/after_mm are at these)")


class PlanPredicted(Strict):
    """The target before and after following the whole plan."""

    before_mm: float | None = Field(description="localisation p95 now, mm (null: not determined yet)")
    after_mm: float | None = Field(description="localisation p95 after every press of the plan, mm")
    target_before: float | None = Field(None, description="the target's figure now (target.units)")
    target_after: float | None = Field(None, description="the target's figure after the plan")


class PlanPress(Strict):
    """One press to do, in order."""

    index: int = Field(ge=0, description="order, from 0")
    mount: Literal["floor", "free"] = Field(description="floor: flat on the robot; free: hand-held")
    x_m: float = Field(description="board centre x in the calibration's reference (floor) frame, m")
    y_m: float = Field(description="board centre y, m")
    yaw_rad: float = Field(description="board rotation about the vertical, rad")
    height_m: float = Field(description="board centre height above the floor, m")
    tilt_rad: list[float] = Field(min_length=2, max_length=2, description="rotations about the "
                                  "board's own x and y axes after the yaw, rad")
    gain: float = Field(description="fraction of the target removed by this press (1 - after it / before it)")
    after_mm: float | None = Field(None, description="localisation p95 after this press, mm")
    target_after: float | None = Field(None, description="the target's figure after this press")
    cameras: list[str] = Field(default_factory=list, description="cameras predicted to see all LEDs")


class Plan(Strict):
    """``plan.json``."""

    schema_version: Literal["pixart.plan/1"] = Field(description="format and major version")
    target: PlanTarget = Field(description="what is minimised")
    predicted: PlanPredicted = Field(description="target before / after the plan")
    presses: list[PlanPress] = Field(description="the presses, in order")
    extra: dict[str, Any] = Field(default_factory=dict, description="candidates, noise, per-height figures")
    provenance: Provenance | None = Field(None, description="tool version, command line")


ARTIFACTS = [("plan.v1", Plan)]
