"""Every knob of the simulator in one validated dataclass (the ``**faults`` of ``simulate.run``)."""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from typing import Any

from pixart_cli.errors import UsageError

log = logging.getLogger(__name__)

FORMATS = ("log", "asc", "blf")
PRESET_NAMES = ("ceiling4", "ceiling16")  # built by simulate/presets.py, one function each
"""Capture formats: candump ``-L`` (our fast writer), python-can's ASC and BLF writers."""

START_TIME_S = 1_765_000_000.0
"""Default Unix time of the first sample (plus a seeded offset of up to 1000 s)."""


@dataclass
class SimOptions:
    """Simulation parameters. Times in seconds, angles in degrees, pixels in px.

    Faults are off when their rate is 0 or their camera is None, except the small defaults that the
    real lab shows every day (single-sample jumps, a few lost frames, a board still moving at the
    start of some presses)."""

    presses: int = 80
    seed: int = 0
    rate_hz: float = 100.0
    noise_px: float = 0.4
    fmt: str = "log"
    gzip: bool = False
    capture_name: str | None = None
    channel: str = "slcan0"
    start_time_s: float | None = None
    duration_s: float | None = None
    # timing
    jitter_s: float = 0.0003
    clock_ppm: float = 100.0
    latency_s: float = 0.0005
    gap_s: tuple[float, float] = (1.0, 3.0)
    lead_in_s: float = 1.0
    # board poses
    tilted_fraction: float = 0.4
    max_tilt_deg: float = 40.0
    tilted_height_m: tuple[float, float] = (0.3, 1.3)
    footprint_margin_m: float = 0.0
    # LED emission
    led_half_angle_deg: float = 17.0
    cutoff_deg: float = 30.0
    fade_deg: float = 2.0
    # truth perturbation of the nominal rig
    exact: bool = False
    focal_frac: float = 0.03
    pp_px: float = 15.0
    alpha_max: float = 0.08
    position_m: float = 0.05
    rotation_deg: float = 2.0
    # faults
    glitch_rate: float = 0.005
    lost_rate: float = 0.001
    sun: bool = False
    sun_camera: int | None = None
    silent_camera: int | None = None
    silent_start_s: float | None = None
    silent_duration_s: float = 20.0
    stuck_camera: int | None = None
    stuck_axis: str = "x"
    stuck_value: int | None = None
    moving_fraction: float = 0.1
    moving_s: float = 0.3
    moving_px: float = 3.0
    max_fault_records: int = 20_000
    block_s: float = 10.0
    # robots driving under the cameras (simulate/robots.py); with duration_s, presses is then a
    # count (0: no calibration board) instead of "as many as fit"
    robots: int = 0
    # board poses to follow instead of drawing them (pixart plan's presses): each
    # (T_ref_board as 16 numbers row-major, tilted); presses is then their count
    plan_poses: tuple[tuple[tuple[float, ...], bool], ...] | None = None

    @classmethod
    def from_kwargs(cls, **kwargs: Any) -> SimOptions:
        """Build from keyword arguments; an unknown name is a UsageError listing the valid ones."""
        names = {f.name for f in dataclasses.fields(cls)}
        aliases = {"truth_rig": "exact", "format": "fmt"}
        clean: dict[str, Any] = {}
        for key, value in kwargs.items():
            key = aliases.get(key, key)
            if key not in names:
                raise UsageError(f"simulate: unknown option {key!r}, choose from {', '.join(sorted(names))}")
            if value is not None or key in ("sun_camera", "silent_camera", "stuck_camera",
                                            "start_time_s", "duration_s", "capture_name",
                                            "stuck_value", "silent_start_s"):
                clean[key] = value
        opts = cls(**clean)
        opts.check()
        return opts

    def check(self) -> None:
        """Raise UsageError naming the first out-of-range option."""
        def bad(name: str, why: str) -> None:
            raise UsageError(f"simulate: {name} = {getattr(self, name)!r}: {why}")

        if self.presses < 0:
            bad("presses", "expected >= 0")
        if self.presses == 0 and self.duration_s is None:
            bad("presses", "expected >= 1 (or give duration_s)")
        if self.robots < 0:
            bad("robots", "expected >= 0")
        if self.robots and self.duration_s is None:
            bad("robots", "robots drive for duration_s: give it")
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 10_000):
            bad("rate_hz", "expected 1..10000 Hz")
        if not (math.isfinite(self.noise_px) and self.noise_px >= 0):
            bad("noise_px", "expected >= 0")
        if self.fmt not in FORMATS:
            bad("fmt", f"choose one of {', '.join(FORMATS)}")
        if self.gzipped and self.fmt != "log":
            bad("gzip", "only the candump log format can be gzip-compressed")
        for name in ("glitch_rate", "lost_rate", "tilted_fraction", "moving_fraction"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 1.0):
                bad(name, "expected a fraction in [0, 1]")
        if self.duration_s is not None and not (self.duration_s > 0 and math.isfinite(self.duration_s)):
            bad("duration_s", "expected > 0")
        if not 0 <= self.max_tilt_deg <= 80:
            bad("max_tilt_deg", "expected 0..80 deg")
        if not 0 < self.cutoff_deg < 90:
            bad("cutoff_deg", "expected 0..90 deg")
        if self.led_half_angle_deg <= 0:
            bad("led_half_angle_deg", "expected > 0")
        if self.stuck_axis not in ("x", "y"):
            bad("stuck_axis", "choose x or y")
        if self.gap_s[0] < 0 or self.gap_s[1] < self.gap_s[0]:
            bad("gap_s", "expected 0 <= min <= max")
        if self.tilted_height_m[0] <= 0 or self.tilted_height_m[1] < self.tilted_height_m[0]:
            bad("tilted_height_m", "expected 0 < min <= max")
        if not 0 <= self.jitter_s < 0.25 / self.rate_hz:
            bad("jitter_s", "expected 0 <= jitter < a quarter of the sample period")
        if self.block_s <= 0.1:
            bad("block_s", "expected > 0.1 s")
        if self.capture_name is not None:
            name = self.capture_name
            if "/" in name or "\\" in name or name in ("truth.json", "rig.json", "", ".", ".."):
                bad("capture_name", "expected a plain file name (no folder), not truth.json or rig.json")
            if not (name.endswith(f".{self.fmt}") or (self.fmt == "log" and name.endswith(".log.gz"))):
                bad("capture_name", f"expected a name ending .{self.fmt}"
                    + (" or .log.gz" if self.fmt == "log" else ""))
        if self.silent_duration_s < 0:
            bad("silent_duration_s", "expected >= 0")

    @property
    def gzipped(self) -> bool:
        """True when the candump log is written gzip-compressed."""
        return self.gzip or (self.capture_name or "").endswith(".gz")

    def capture_file_name(self) -> str:
        """File name of the capture inside the output folder."""
        if self.capture_name:
            return self.capture_name
        return f"capture.{self.fmt}" + (".gz" if self.gzip else "")
