"""Simulator ground truth, ``truth.json``."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field, SerializerFunctionWrapHandler, model_serializer

from pixart_cli.models.base import Matrix4, Strict, omit_none


class TruthCamera(Strict):
    """The true state of one simulated camera."""

    name: str = Field(description="camera name")
    camera_id: int = Field(description="global camera id")
    model: str = Field(description="camera model")
    values: list[float] = Field(description="true intrinsics, registry order")
    T_ref_cam: Matrix4 = Field(description="true pose: camera frame to reference frame")
    phase_s: float | None = Field(None, description="time of the camera's sample 0 after t_start_s, s")
    period_s: float | None = Field(None, description="true sample period (clock offset included), s")
    latency_s: float | None = Field(None, description="host receive delay after the sample, s")


class TruthSighting(Strict):
    """Which LEDs of a press one camera saw, and in how many samples."""

    camera_id: int = Field(description="camera id")
    samples: list[int] = Field(description="per LED: samples in which the LED was logged")
    uv: list[list[float] | None] = Field(description="per LED: true (noise-free) projection, px, or null")
    angle_deg: list[float] | None = Field(None, description="per LED: angle between LED axis and camera, deg")
    brightness: list[float] | None = Field(
        None, description="per LED: relative intensity toward the camera (1 on the LED axis)")


class TruthPress(Strict):
    """One simulated button press (board pose)."""

    index: int = Field(description="press index, from 0")
    t_press_s: float = Field(description="time of the press (start of the lead), Unix s")
    T_ref_board: Matrix4 = Field(description="true board pose")
    tilted: bool = Field(description="tilted by hand (false: flat on the robot)")
    moving_start: bool = Field(False, description="the board was still moving at the start")
    sightings: list[TruthSighting] = Field(default_factory=list, description="per camera that saw any LED")
    tilt_deg: float | None = Field(None, description="tilt of the board normal from vertical, deg")
    led_on_s: list[float] | None = Field(None, description="per LED: Unix time it switches on, s")
    led_off_s: list[float] | None = Field(None, description="per LED: Unix time it switches off, s")
    moving_until_s: float | None = Field(None, description="end of the moving start, Unix s")


class TruthFault(Strict):
    """A fault the simulator injected."""

    kind: str = Field(description="jump, lost, silent, stuck_axis, sun, moving")
    camera_id: int | None = Field(None, description="camera affected")
    t_start_s: float | None = Field(None, description="start, Unix s")
    t_end_s: float | None = Field(None, description="end, Unix s")
    detail: str | None = Field(None, description="free text")


class TruthRobot(Strict):
    """The true path of one simulated robot."""

    name: str = Field(description="robot name (as in the rig's robots)")
    blink_phase_s: float | None = Field(None, description="time into its blink cycle at t_start_s, s")
    outer_seen_s: list[Annotated[list[float], Field(min_length=2, max_length=2)]] | None = Field(
        None, description="[start, end] Unix s: runs of samples in which some camera reported one "
        "of the robot's outer LEDs (in a slot: lit, in view and not crowded out of the 4 slots)")
    trajectory: list[Annotated[list[float], Field(min_length=4, max_length=4)]] = Field(
        description="[t_s (Unix s), x_m, y_m, theta_rad] of the robot's reference point at the LED "
        "height, reference frame, one row per sample of the truth rate (100 Hz)")


class Truth(Strict):
    """``truth.json``: what really happened in a simulation."""

    schema_version: Literal["pixart.truth/1"] = Field(description="format and major version")
    seed: int = Field(description="random seed")
    noise_px: float = Field(description="pixel noise sigma per coordinate")
    rate_hz: float = Field(description="sample rate")
    cameras: list[TruthCamera] = Field(description="true cameras")
    presses: list[TruthPress] = Field(description="true presses")
    faults: list[TruthFault] = Field(default_factory=list, description="injected faults")
    fault_counts: dict[str, int] = Field(
        default_factory=dict, description="per fault kind: events injected (faults lists at most "
        "max_fault_records single-sample events)")
    capture: str | None = Field(None, description="capture file name in the same folder")
    format: str | None = Field(None, description="capture format: log, asc or blf")
    t_start_s: float | None = Field(None, description="capture start (time 0 of phase_s), Unix s")
    t_end_s: float | None = Field(None, description="capture end, Unix s")
    n_frames: int | None = Field(None, description="CAN frames written")
    exact: bool | None = Field(None, description="true: the nominal rig was used as the truth")
    options: dict[str, Any] | None = Field(None, description="every simulator option, for reruns")
    robots: list[TruthRobot] | None = Field(None, description="simulated robots and their true paths")

    @model_serializer(mode="wrap")
    def _drop_absent_robots(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        """A run without robots is written as before (no ``robots`` key)."""
        return omit_none(handler(self), "robots")


ARTIFACTS = [("truth.v1", Truth)]
