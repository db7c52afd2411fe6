"""The bundled rigs: ``ceiling4`` (the lab, equal to samples/rig.json) and ``ceiling16`` (4x4 grid)."""

from __future__ import annotations

import logging
import math
from typing import Any

from pixart_cli.errors import UsageError
from pixart_cli.models.rig import Rig
from pixart_cli.simulate.options import PRESET_NAMES

log = logging.getLogger(__name__)

HEIGHT_M = 2.6
NOMINAL_EUCM = [0.01, 1.0, 1175.0, 1175.0, 512.0, 384.0]
"""Nominal intrinsics a user would write: alpha, beta, fu, fv, u0, v0 (focal from the ~46 deg FOV)."""


def _yaw_rotvec(k: int) -> list[float]:
    """Rotation vector (rounded to 4 decimals, as a user writes it) of camera k's yaw pattern:
    looking down, yawed ``(k % 4 - 2) * 90`` deg, so camera 2 has ``[pi, 0, 0]``."""
    yaw = (k % 4 - 2) * math.pi / 2
    rv = [math.pi * math.cos(yaw / 2), math.pi * math.sin(yaw / 2), 0.0]
    return [round(v, 4) + 0.0 for v in rv]


def _camera(k: int, x: float, y: float) -> dict[str, Any]:
    return {"name": f"cam{k:02d}", "camera_id": k, "model": "eucm", "values": list(NOMINAL_EUCM),
            "pose_guess": {"value": [x, y, HEIGHT_M, *_yaw_rotvec(k)], "sigma_m": 0.1,
                           "sigma_rad": 0.2}}


def _rig(name: str, cameras: list[dict[str, Any]]) -> Rig:
    return Rig.model_validate({
        "schema_version": "pixart.rig/1",
        "name": name,
        "can": {"base_id": 100, "bitrate": 1_000_000, "absent_rule": "y1023"},
        "image": {"width": 1024, "height": 768},
        "board": {"points_m": [[0, 0.12, 0], [0, 0, 0], [0.262, 0, 0], [0.262, 0.12, 0]],
                  "blink": {"lead_s": 0.2, "on_s": 0.1, "off_s": 0.1}, "height_m": 0.45},
        "sample_rate_hz": 100,
        "cameras": cameras,
    })


def ceiling4() -> Rig:
    """The lab: 4 cameras at the corners of a 1x1 m square, 2.6 m up, counter-clockwise from the
    origin, each yawed 90 deg more than the last."""
    corners = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
    return _rig("lab ceiling, 4 cameras", [_camera(k, x, y) for k, (x, y) in enumerate(corners)])


def ceiling16() -> Rig:
    """A 4x4 grid at 1 m pitch, 2.6 m up; camera ``4*row + col`` at ``(col, row)``, yawed as ceiling4."""
    cams = [_camera(4 * row + col, float(col), float(row)) for row in range(4) for col in range(4)]
    return _rig("ceiling grid, 16 cameras", cams)


PRESETS = dict(zip(PRESET_NAMES, (ceiling4, ceiling16), strict=True))


def preset(name: str) -> Rig:
    """The preset rig called ``name``; UsageError listing the choices for an unknown one."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise UsageError(f"unknown preset {name!r}, choose one of {', '.join(PRESETS)}") from None
