"""Simulator ground truth, ``truth.json``."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from pixart_cli.models.base import Matrix4, Strict


class TruthCamera(Strict):
    """The true state of one simulated camera."""

    name: str = Field(description="camera name")
    camera_id: int = Field(description="global camera id")
    model: str = Field(description="camera model")
    values: list[float] = Field(description="true intrinsics, registry order")
    T_ref_cam: Matrix4 = Field(description="true pose: camera frame to reference frame")


class TruthSighting(Strict):
    """Which LEDs of a press one camera saw, and in how many samples."""

    camera_id: int = Field(description="camera id")
    samples: list[int] = Field(description="per LED: samples in which the LED was logged")
    uv: list[list[float] | None] = Field(description="per LED: true (noise-free) projection, px, or null")


class TruthPress(Strict):
    """One simulated button press (board pose)."""

    index: int = Field(description="press index, from 0")
    t_press_s: float = Field(description="time of the press (start of the lead), Unix s")
    T_ref_board: Matrix4 = Field(description="true board pose")
    tilted: bool = Field(description="tilted by hand (false: flat on the robot)")
    moving_start: bool = Field(False, description="the board was still moving at the start")
    sightings: list[TruthSighting] = Field(default_factory=list, description="per camera that saw any LED")


class TruthFault(Strict):
    """A fault the simulator injected."""

    kind: str = Field(description="jump, lost, silent, stuck_axis, sun, moving")
    camera_id: int | None = Field(None, description="camera affected")
    t_start_s: float | None = Field(None, description="start, Unix s")
    t_end_s: float | None = Field(None, description="end, Unix s")
    detail: str | None = Field(None, description="free text")


class Truth(Strict):
    """``truth.json``: what really happened in a simulation."""

    schema_version: Literal["pixart.truth/1"] = Field(description="format and major version")
    seed: int = Field(description="random seed")
    noise_px: float = Field(description="pixel noise sigma per coordinate")
    rate_hz: float = Field(description="sample rate")
    cameras: list[TruthCamera] = Field(description="true cameras")
    presses: list[TruthPress] = Field(description="true presses")
    faults: list[TruthFault] = Field(default_factory=list, description="injected faults")


ARTIFACTS = [("truth.v1", Truth)]
