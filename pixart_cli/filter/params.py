"""The filter's parameters (:class:`FilterParams`, defaults from the rig's blink timing) and the
rejection reasons it counts."""

from __future__ import annotations

import logging
import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from pixart_cli.errors import InvalidInput
from pixart_cli.formats.capture import CaptureStatus
from pixart_cli.models.rig import Rig

log = logging.getLogger(__name__)


REASONS = ("jump", "short", "long", "drift", "stuck_axis")


class FilterParams(BaseModel):
    """Thresholds of the filter. ``None`` values are derived from the rig by :meth:`resolved`."""

    model_config = ConfigDict(extra="forbid")

    gate_px: float = Field(6.0, gt=0, description="largest move of a blob between linked samples, px")
    max_gap_samples: int = Field(5, ge=1, le=20, description="link samples up to this many apart "
                                 "(bridges lost samples and single-sample jumps)")
    min_samples: int | None = Field(None, ge=2, description="fewest samples in a blink "
                                    "(default: max(3, half of on_s * rate))")
    max_samples: int | None = Field(None, ge=2, description="most samples in a blink "
                                    "(default: 1.5 * on_s * rate + 2)")
    outlier_sigma: float = Field(4.0, gt=0, description="drop samples farther than this many "
                                 "robust sigmas from the median (2-D distance)")
    outlier_floor_px: float = Field(1.5, ge=0, description="never drop samples closer than this, px")
    drift_f: float = Field(15.0, gt=0, description="F statistic of the two position-vs-time slopes "
                           "above which a blink drifts")
    drift_min_px: float = Field(0.3, ge=0, description="a drift smaller than this over the blink is "
                                "accepted whatever its significance, px")
    stuck_px: float = Field(0.5, ge=0, description="largest change of a stuck coordinate between "
                            "blinks, px")
    stuck_min_blinks: int = Field(4, ge=2, description="consecutive blinks of a camera sharing one "
                                  "coordinate (within stuck_px) that mark a stuck axis")
    min_stderr_px: float = Field(0.05, ge=0, description="floor of a blink's standard error, px")
    spread_prior_dof: float = Field(20.0, ge=0, description="weight (degrees of freedom) of the "
                                    "camera's median spread in each blink's standard error")
    quantum_px: float = Field(1.0, ge=0, description="step of the sensor's coordinates (integer "
                              "pixels): adds the rounding bias that noise does not average out")
    batch_frames: int = Field(65536, ge=16, description="frames processed per batch")

    def resolved(self, rig: Rig) -> FilterParams:
        """A copy with every derived threshold filled in from the rig's blink timing and rate."""
        per_on = rig.board.blink.on_s * rig.sample_rate_hz
        values = self.model_dump()
        if values["min_samples"] is None:
            values["min_samples"] = max(3, int(math.floor(0.5 * per_on)))
        if values["max_samples"] is None:
            values["max_samples"] = int(math.ceil(1.5 * per_on)) + 2
        if values["max_samples"] < values["min_samples"]:
            raise InvalidInput(f"filter parameters: max_samples {values['max_samples']} is below "
                               f"min_samples {values['min_samples']}")
        return FilterParams(**values)

    @property
    def min_n(self) -> int:
        """``min_samples`` of resolved parameters."""
        if self.min_samples is None:
            raise ValueError("FilterParams not resolved: call resolved(rig) first")
        return self.min_samples

    @property
    def max_n(self) -> int:
        """``max_samples`` of resolved parameters."""
        if self.max_samples is None:
            raise ValueError("FilterParams not resolved: call resolved(rig) first")
        return self.max_samples


def params_from_options(values: dict[str, Any], extra: tuple[str, ...] = ()) -> FilterParams:
    """FilterParams from option values and ``NAME=VALUE`` strings; UsageError naming the bad one."""
    from pydantic import ValidationError

    from pixart_cli.errors import UsageError

    merged = dict(values)
    for item in extra:
        name, sep, text = item.partition("=")
        name = name.strip().replace("-", "_")
        if not sep or name not in FilterParams.model_fields:
            raise UsageError(f"--param {item!r}: expected NAME=VALUE with NAME one of "
                             f"{', '.join(FilterParams.model_fields)}")
        merged[name] = text.strip()
    try:
        return FilterParams(**merged)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        raise UsageError(f"filter parameter {err['loc'][0]}: {err['msg']}") from None


def session_mount(status: CaptureStatus, rig: Rig, mount: str | None, height_m: float | None,
                  where: str) -> tuple[Literal["floor", "free"], float | None]:
    """(mount, board height) of a session: the options, else the capture header, else free / the
    rig's board.height_m. A floor session without any height is InvalidInput."""
    head = status.header
    m = mount or (head.mount if head is not None else None) or "free"
    if m == "free":
        return "free", None
    h = height_m if height_m is not None else (head.board_height_m if head is not None else None)
    h = h if h is not None else rig.board.height_m
    if h is None:
        raise InvalidInput(f"{where}: a floor session needs the board height: give "
                           "--board-height-m or set board.height_m in the rig")
    return "floor", float(h)
