"""``pixart track`` output: one JSON line per robot pose (``tracks.jsonl``)."""

from __future__ import annotations

from pydantic import Field

from pixart_cli.models.base import Strict


class TrackPose(Strict):
    """One line of ``tracks.jsonl``: a robot's pose at one camera sample, in the calibration's
    reference frame (x, y of the robot's reference point at its LED height; theta from +x to the
    robot's +x axis, counter-clockwise seen from above)."""

    t_s: float = Field(description="time of the camera sample the pose belongs to, Unix s")
    robot: str = Field(min_length=1, description="robot name (from the rig's robots)")
    x_m: float = Field(description="x, reference frame, m")
    y_m: float = Field(description="y, reference frame, m")
    theta_rad: float = Field(ge=-3.1416, le=3.1416, description="heading in (-pi, pi], rad")
    sigma_xy_mm: float = Field(ge=0, description="position standard deviation (sqrt of the mean of "
                               "the filter's x and y variances), mm")
    sigma_theta_rad: float = Field(ge=0, description="heading standard deviation, rad")
    cameras: list[str] = Field(description="cameras whose samples were fused since the previous line")
    leds: int = Field(ge=0, description="LED sightings fused into this pose (0: prediction only)")


ARTIFACTS = [("track.v1.pose", TrackPose)]
