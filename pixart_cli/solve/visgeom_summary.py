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
    if any(c.position_sigma_m is not None for c in result.cameras):
        lines.append("position sigma x y z (mm): absolute (includes the frame's own uncertainty) / "
                     "relative to the rig (common rigid motion removed):")
        for c in result.cameras:
            ab = "n/a" if c.position_sigma_m is None else " ".join(f"{1e3 * v:.2f}" for v in c.position_sigma_m)
            rel = ("n/a" if c.relative_position_sigma_m is None
                   else " ".join(f"{1e3 * v:.2f}" for v in c.relative_position_sigma_m))
            lines.append(f"  {c.name}: {ab} / {rel}")
    lines.append("reprojection error:")
    for c in result.cameras:
        if c.rms_px is not None:
            lines.append(f"  {c.name}: rms {c.rms_px:.4f} px per point (OpenCV), "
                         f"{c.rms_px / np.sqrt(2):.4f} px per coordinate (visgeom's cost), "
                         f"{c.n_points} points, {c.n_outliers} outliers")
    if result.rms_px is not None:
        lines.append(f"  all: rms {result.rms_px:.4f} px per point (OpenCV), "
                     f"{result.rms_px / np.sqrt(2):.4f} px per coordinate (visgeom)")
    cv = result.cross_validation
    if cv:
        lines.append("cross-validation (even / odd presses), measured vs predicted by the halves' sigmas:")
        for e in cv.get("cameras", []):
            lines.append(f"  {e['camera']}: position {e['position_difference_mm']} mm vs "
                         f"{e.get('position_difference_predicted_mm')} mm, projection rms "
                         f"{_fmt(e.get('projection_rms_px'))} px vs {_fmt(e.get('projection_predicted_rms_px'))} px")
        lines.append(f"  ratio measured / predicted: positions {cv.get('position_ratio')}, "
                     f"projections {cv.get('projection_ratio')} (about 1 when the sigmas are real)")
    for w in result.warnings:
        lines.append(f"warning: {w.message}" + (f" -> {w.advice}" if w.advice else ""))
    return "\n".join(lines)


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3g}"
