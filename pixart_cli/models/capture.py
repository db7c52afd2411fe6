"""The capture file, ``raw.json``: JSON Lines, one header, chunk lines, one trailer.

Each line is one JSON object with a ``type`` of ``header``, ``chunk`` or ``trailer``. A chunk holds a
block of frames as columnar arrays (one entry per frame, in receive order). A reader accepts a file
with no trailer (the capture was killed) and a torn last line, and says so.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from pixart_cli.models.base import Strict
from pixart_cli.models.rig import Rig

CAPTURE_VERSION = "pixart.capture/1"


class CaptureHeader(Strict):
    """First line of a capture."""

    schema_version: Literal["pixart.capture/1"] = Field(description="format and major version")
    type: Literal["header"] = Field(description="line type")
    source: dict[str, Any] = Field(
        description="where frames came from: {kind: live|log, interface, channel, bitrate} or "
        "{kind: log, path, format, sha256}"
    )
    rig: Rig | None = Field(None, description="the rig used for decoding (null: default CAN mapping)")
    base_id: int = Field(description="CAN root id used for decoding")
    absent_rule: str = Field("y1023", description="absent-point rule used for decoding")
    start_time_s: float | None = Field(None, description="receive time of the first frame, Unix s")
    tool_version: str = Field(description="pixart_cli version")
    argv: list[str] = Field(default_factory=list, description="command line")
    mount: Literal["floor", "free"] | None = Field(
        None, description="how the board was carried (``pixart filter --mount`` default): floor or free")
    board_height_m: float | None = Field(None, description="floor sessions: board plane height, m")


class CaptureChunk(Strict):
    """A block of frames, columnar. Every list has one entry per frame."""

    type: Literal["chunk"] = Field(description="line type")
    seq: int = Field(ge=0, description="chunk number, from 0")
    t_s: list[float] = Field(description="host receive time, Unix s")
    can_id: list[int] = Field(description="arbitration id")
    dlc: list[int] = Field(description="data length code")
    data: list[str] = Field(description="payload as hex, 2 digits per byte")
    camera_id: list[int | None] = Field(description="decoded global camera id (null: not a camera id)")
    slot: list[int | None] = Field(description="first point slot carried: 0 (even offset) or 2 (odd)")
    xa: list[int | None] = Field(description="x of the first point, null when absent")
    ya: list[int | None] = Field(description="y of the first point, null when absent")
    xb: list[int | None] = Field(description="x of the second point, null when absent")
    yb: list[int | None] = Field(description="y of the second point, null when absent")


class CameraHealth(Strict):
    """What the capture saw of one camera."""

    camera_id: int = Field(description="global camera id")
    name: str | None = Field(None, description="camera name from the rig")
    frames: int = Field(0, description="frames received")
    points: int = Field(0, description="present points")
    absent_points: int = Field(0, description="absent point slots")
    rate_hz: float | None = Field(None, description="sample rate actually seen, Hz")
    silent_periods: list[list[float]] = Field(
        default_factory=list, description="[start_s, end_s] gaps longer than a few sample periods"
    )
    stuck_axis: str | None = Field(None, description="'x' or 'y' when one coordinate never changes")
    in_rig: bool = Field(True, description="false when the id is on the bus but not in the rig")
    seen: bool = Field(True, description="false when the rig lists the camera but it never spoke")
    silent_count: int = Field(0, ge=0, description="number of silent periods (the list keeps the first few)")
    first_s: float | None = Field(None, description="receive time of the camera's first frame, Unix s")
    last_s: float | None = Field(None, description="receive time of the camera's last frame, Unix s")
    out_of_image: int = Field(0, ge=0, description="points outside the rig's image (x >= width or "
                              "y >= height), rejected: stored as absent and not counted as points")


class CaptureTrailer(Strict):
    """Last line of a clean capture: the counts."""

    type: Literal["trailer"] = Field(description="line type")
    frames: int = Field(description="frames stored")
    points: int = Field(0, description="present points")
    absent_points: int = Field(0, description="absent point slots")
    malformed: int = Field(0, description="malformed lines or frames (bad DLC, garbage)")
    malformed_lines: list[int] = Field(default_factory=list, description="first few malformed line numbers")
    unknown_ids: dict[str, int] = Field(default_factory=dict, description="hex id -> count of non-camera frames")
    error_frames: int = Field(0, description="CAN error frames")
    remote_frames: int = Field(0, description="remote frames")
    fd_frames: int = Field(0, description="CAN FD frames (not decoded)")
    dropcount: int = Field(0, description="sum of candump DROPCOUNT reports / adaptor drops")
    end_time_s: float | None = Field(None, description="receive time of the last frame")
    stop_reason: str = Field("end", description="end, duration, frames, signal, bus_error, invalid (--strict or an unreadable log), truncated (a cut log)")
    cameras: list[CameraHealth] = Field(default_factory=list, description="health per camera")
    problems: list[str] = Field(
        default_factory=list,
        description="first few problems as text, e.g. 'line 12: remote frame 068#R' (all kinds)",
    )
    lines: int | None = Field(None, description="lines (text logs) or messages (other formats) read")
    reconnects: int = Field(0, ge=0, description="times the bus was reopened (--reconnect)")
    error: str | None = Field(None, description="the error that stopped the capture, one line")


ARTIFACTS = [
    ("capture.v1.header", CaptureHeader),
    ("capture.v1.chunk", CaptureChunk),
    ("capture.v1.trailer", CaptureTrailer),
]
