"""Warnings of the filter stage that name a camera and the fix."""

from __future__ import annotations

import logging

from pixart_cli.models.blinks import Blinks
from pixart_cli.models.rig import Rig

log = logging.getLogger("pixart_cli.filter.stage")


def warn_empty(out: Blinks, rig: Rig, where: str) -> None:
    """One warning per rig camera that gave no blink, with the likely fix."""
    names = {c.camera_id: c.name for c in rig.cameras}
    for c in out.cameras:
        if c.blinks:
            continue
        if not c.frames:
            log.warning("%s: camera %s (id %d) sent no frame: check its power and wiring, or its "
                        "camera_id in the rig", where, names.get(c.camera_id), c.camera_id)
        else:
            log.warning("%s: camera %s (id %d) got no points (%d frames, %d samples, no blink kept): "
                        "drive the board under it, or check that nothing covers it", where,
                        names.get(c.camera_id), c.camera_id, c.frames, c.samples)
