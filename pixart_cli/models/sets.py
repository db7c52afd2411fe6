"""Board observations, ``sets.json``: the output of ``pixart merge``."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field

from pixart_cli.models.base import InputFile, Strict

UV = Annotated[list[float], Field(min_length=2, max_length=2)]


class Press(Strict):
    """One button press (one board pose), found once across cameras."""

    press: int = Field(description="press index in this file, from 0")
    session: str = Field(description="session the press came from")
    t_start_s: float = Field(description="time LED 1 switched on, Unix s")
    cameras: list[int] = Field(description="camera ids with an observation of this press")


class Session(Strict):
    """One session merged: how its board was carried (from ``pixart filter --mount``)."""

    name: str = Field(description="session name")
    mount: Literal["floor", "free"] = Field("free", description="floor: flat on the robot at "
                                            "board_height_m (3-DoF poses); free: hand-held (6-DoF)")
    board_height_m: float | None = Field(None, description="floor sessions: board plane height, m")


class Observation(Strict):
    """One camera's view of the board in one press."""

    press: int = Field(description="press index")
    camera_id: int = Field(description="global camera id")
    camera: str | None = Field(None, description="camera name from the rig")
    points: list[UV | None] = Field(min_length=1, description="per LED: [u, v] px, or null when not seen")
    stderr_px: list[float | None] = Field(description="per LED: standard error per coordinate, px")
    complete: bool = Field(description="true when every LED was seen")


class RejectedPress(Strict):
    """A group of blinks that did not fit the blink schedule."""

    session: str = Field(description="session")
    t_s: float = Field(description="time of the first blink, Unix s")
    reason: str = Field(description="why it was rejected")
    cameras: list[int] = Field(default_factory=list, description="cameras involved")


class Sets(Strict):
    """``sets.json``."""

    schema_version: Literal["pixart.sets/1"] = Field(description="format and major version")
    sources: list[InputFile] = Field(default_factory=list, description="blink files merged")
    n_points: int = Field(4, description="LEDs on the board")
    presses: list[Press] = Field(description="presses")
    observations: list[Observation] = Field(description="board observations, by press then camera")
    rejected: list[RejectedPress] = Field(default_factory=list, description="presses rejected")
    sessions: list[Session] = Field(default_factory=list,
                                    description="sessions merged, with their mount (none listed: all free)")
    summary: dict[str, Any] = Field(
        default_factory=dict,
        description="per camera complete/partial counts and per camera pair shared presses",
    )


ARTIFACTS = [("sets.v1", Sets)]
