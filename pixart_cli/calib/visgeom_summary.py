"""A visgeom-style text summary of a result for ``pixart solve -v`` (stderr)."""

from __future__ import annotations

import numpy as np

from pixart_cli import geometry
from pixart_cli.models.result import Result


def render(result: Result) -> str:
    """Intrinsics per camera (visgeom prints the value vector), transforms as [t, rotvec], RMS figures
    labelled with their convention."""
    lines = ["intrinsics (value, then sigma; null = undetermined or fixed):"]
    for c in result.cameras:
        vals = " ".join(f"{v:.6g}" for v in c.values)
        sig = " ".join("null" if s is None else f"{s:.3g}" for s in c.sigma)
        lines.append(f"  {c.name} ({c.model}): {vals}")
        lines.append(f"  {' ' * len(c.name)}   sigma: {sig}")
    lines.append("transforms T_ref_cam [tx ty tz rx ry rz] (m, rad):")
    for c in result.cameras:
        rt = geometry.T_to_rt(np.asarray(c.T_ref_cam))
        lines.append(f"  {c.name}: " + " ".join(f"{v:.6g}" for v in rt))
    lines.append("reprojection error:")
    for c in result.cameras:
        if c.rms_px is not None:
            lines.append(f"  {c.name}: rms {c.rms_px:.4f} px per point (OpenCV), "
                         f"{c.rms_px / np.sqrt(2):.4f} px per coordinate (visgeom's cost), "
                         f"{c.n_points} points, {c.n_outliers} outliers")
    if result.rms_px is not None:
        lines.append(f"  all: rms {result.rms_px:.4f} px per point (OpenCV), "
                     f"{result.rms_px / np.sqrt(2):.4f} px per coordinate (visgeom)")
    for w in result.warnings:
        lines.append(f"warning: {w.message}" + (f" -> {w.advice}" if w.advice else ""))
    return "\n".join(lines)
