"""Averaged LED blinks, ``blinks.json``: the output of ``pixart filter``."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from pixart_cli.models.base import InputFile, Strict


class BlinkRecord(Strict):
    """One LED seen continuously by one camera for about ``on_s``."""

    camera_id: int = Field(description="global camera id")
    t_start_s: float = Field(description="first sample, Unix s")
    t_end_s: float = Field(description="last sample, Unix s")
    n_samples: int = Field(description="samples averaged")
    u: float = Field(description="robust mean x, px")
    v: float = Field(description="robust mean y, px")
    spread_px: float = Field(description="robust spread of the samples (per coordinate sigma), px")
    stderr_px: float = Field(description="standard error of the mean position per coordinate, px")
    slot: int | None = Field(None, description="slot the blob mostly occupied")
    n_outliers: int = Field(0, description="samples dropped as outliers (2-D distance from the median)")
    drift_px: float | None = Field(None, description="fitted position change over the blink, px")
    spread_xy_px: list[float] | None = Field(None, min_length=2, max_length=2,
                                             description="sample standard deviation of x and of y, px")


class TimingOnly(Strict):
    """A blink-like track rejected for its position (drift, stuck axis) whose timing still shows
    that an LED was on: merge uses it to place presses, never for positions."""

    camera_id: int = Field(description="global camera id")
    t_start_s: float = Field(description="first sample, Unix s")
    t_end_s: float = Field(description="last sample, Unix s")
    reason: str = Field(description="why its position was rejected")


class FilterCameraSummary(Strict):
    """Per-camera counts of the filter."""

    camera_id: int = Field(description="global camera id")
    blinks: int = Field(0, description="blinks kept")
    rejected: dict[str, int] = Field(default_factory=dict, description="reason -> count")
    samples: int = Field(0, description="samples (frames reassembled by time) with a point")
    frames: int = Field(0, description="frames of this camera read")
    stuck_axis: str | None = Field(None, description="'x' or 'y' when one coordinate is constant "
                                   "across different blinks (the camera's blinks are rejected)")


class Blinks(Strict):
    """``blinks.json``."""

    schema_version: Literal["pixart.blinks/1"] = Field(description="format and major version")
    session: str = Field(description="session name (default: the capture file's stem)")
    mount: Literal["floor", "free"] = Field(
        "free", description="how the board was carried in this session: floor (flat on the robot at "
        "board_height_m, 3-DoF poses x, y, yaw) or free (hand-held, 6-DoF poses)")
    board_height_m: float | None = Field(
        None, description="floor sessions: height of the board plane above the floor, m")
    source: InputFile | None = Field(None, description="the capture read")
    params: dict[str, Any] = Field(default_factory=dict, description="thresholds used")
    blinks: list[BlinkRecord] = Field(description="blinks, ordered by start time then camera")
    cameras: list[FilterCameraSummary] = Field(default_factory=list, description="per-camera counts")
    rejected: dict[str, int] = Field(default_factory=dict, description="reason -> count, all cameras")
    timing_only: list[TimingOnly] = Field(default_factory=list,
                                          description="rejected blink-like tracks, timing evidence")
    frames: int = Field(0, description="capture frames read")
    capture_complete: bool | None = Field(None, description="false when the capture had no trailer "
                                          "or a torn last line")
    rig_cameras: dict[str, str] = Field(default_factory=dict,
                                        description="camera id (as text) -> rig camera name")


ARTIFACTS = [("blinks.v1", Blinks)]
