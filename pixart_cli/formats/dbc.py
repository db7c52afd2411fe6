"""A DBC database of the rig's camera frames, so ``candump slcan0 | cantools decode pixart.dbc`` works.

One message per CAN id (two per camera: points 0/1 on the even offset, 2/3 on the odd one), DLC 8,
four big-endian unsigned 16-bit signals ``x<i>, y<i>, x<j>, y<j>`` with Motorola start bits 7, 23,
39 and 55 (``start|16@0+``), and the value 1023 named ``absent`` on the coordinates the rig's absent
rule looks at (y for ``y1023``, x and y for ``xy1023``, none for ``none``).
"""

from __future__ import annotations

import logging
import re

from pixart_cli import protocol
from pixart_cli.models.rig import Rig

log = logging.getLogger(__name__)

START_BITS = (7, 23, 39, 55)
NODE = "PIXART"


def _ident(text: str) -> str:
    """A C identifier (DBC names) from a camera name."""
    out = re.sub(r"[^A-Za-z0-9_]", "_", text)
    return out if out and not out[0].isdigit() else f"c_{out}"


def render(rig: Rig | None) -> str:
    """The DBC text for ``rig`` (None: the default mapping with 16 cameras named cam00..cam15)."""
    base = rig.can.base_id if rig is not None else protocol.Mapping().base_id
    rule = rig.can.absent_rule if rig is not None else "y1023"
    cams = ([(c.camera_id, c.name) for c in sorted(rig.cameras, key=lambda c: c.camera_id)]
            if rig is not None else [(i, f"cam{i:02d}") for i in range(16)])
    named = {"y1023": ("y",), "xy1023": ("x", "y"), "none": ()}[rule]
    lines = ['VERSION ""', "", "", "NS_ :", "", "BS_:", "", f"BU_: {NODE}", "", ""]
    comments: list[str] = []
    values: list[str] = []
    for cam_id, name in cams:
        for pair in (0, 1):
            can_id = base + 2 * cam_id + pair
            if can_id > 0x7FF:
                raise ValueError(f"camera {cam_id} ({name}): CAN id {can_id:#x} is not an 11-bit id")
            slots = (2 * pair, 2 * pair + 1)
            lines.append(f"BO_ {can_id} {_ident(name)}_p{slots[0]}{slots[1]}: 8 {NODE}")
            signals = [f"{axis}{slot}" for slot in slots for axis in ("x", "y")]
            for sig, start in zip(signals, START_BITS, strict=True):
                lines.append(f' SG_ {sig} : {start}|16@0+ (1,0) [0|65535] "px" Vector__XXX')
                if sig[0] in named:
                    values.append(f'VAL_ {can_id} {sig} {protocol.ABSENT} "absent" ;')
            lines.append("")
            comments.append(f'CM_ BO_ {can_id} "camera {cam_id} ({name}), points {slots[0]} and '
                            f'{slots[1]}; absent rule {rule}";')
    return "\n".join([*lines, "", *comments, "", *values, ""]) + "\n"
