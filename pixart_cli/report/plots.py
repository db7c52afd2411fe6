"""The report's figures, drawn with matplotlib's Agg canvas (no pyplot, no display) and embedded as
``data:image/png;base64`` URIs.

Pixels: u right, v down (plots of the image invert the v axis); metres in the reference frame.
"""

from __future__ import annotations

import base64
import io as _io
import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from pixart_cli.report.footprint import Footprint

log = logging.getLogger(__name__)

DPI = 100
COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
          "#bcbd22", "#17becf"]


@dataclass
class Image:
    """An embedded PNG: data URI and its size in pixels."""

    uri: str
    width: int
    height: int
    alt: str


def _legend(ax: Any, **kwargs: Any) -> None:
    """Draw ``ax``'s legend only when it has labelled artists (matplotlib warns on an empty one,
    e.g. footprints that all miss the board plane)."""
    handles, _ = ax.get_legend_handles_labels()
    if handles:
        ax.legend(**kwargs)


def new_figure(width_in: float, height_in: float, margins: dict[str, float] | None = None) -> Figure:
    """A figure on the Agg canvas (independent of pyplot's global state): laid out by matplotlib's
    constrained layout, or with fixed ``margins`` (``subplots_adjust`` arguments) for a figure drawn
    once per camera, where the layout engine's text measuring cost ~0.3 s a figure (more than the
    drawing: 16 cameras, 4.5 s of an 8 s report)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=DPI, layout=None if margins else "constrained")
    FigureCanvasAgg(fig)
    if margins:
        fig.subplots_adjust(**margins)
    return fig


#: the per-camera figure's fixed layout (12 x 3.6 in: room for the tick labels and axis titles)
CAMERA_MARGINS = {"left": 0.065, "right": 0.99, "bottom": 0.14, "top": 0.91, "wspace": 0.3}


def to_image(fig: Figure, alt: str) -> Image:
    """Render ``fig`` to PNG and wrap it as a data URI."""
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    data = buf.getvalue()
    # PNG IHDR: width and height are big-endian uint32 at bytes 16..24
    width = int.from_bytes(data[16:20], "big")
    height = int.from_bytes(data[20:24], "big")
    uri = "data:image/png;base64," + base64.b64encode(data).decode("ascii")
    return Image(uri, width, height, alt)


def camera_figure(name: str, res: dict[str, np.ndarray], size: tuple[int, int],
                  rms_px: float | None) -> Image:
    """Residual scatter (du, dv), histogram of |residual| and image coverage of one camera.

    ``res``: ``du``, ``dv`` (N,) px (may be empty), ``outlier`` (N,) bool, ``u``, ``v`` (M,) px of
    observed board points (from the residuals or the sets).
    """
    fig = new_figure(12.0, 3.6, CAMERA_MARGINS)
    ax1, ax2, ax3 = fig.subplots(1, 3, width_ratios=[1, 1.1, 1.35])
    du, dv, out = res["du"], res["dv"], res["outlier"]
    if du.size:
        ax1.scatter(du[~out], dv[~out], s=6, alpha=0.6, color=COLORS[0], label="inlier")
        if out.any():
            ax1.scatter(du[out], dv[out], s=18, marker="x", color="#d62728", label="outlier")
        lim = float(max(np.abs(np.concatenate([du, dv])).max(), 1e-3)) * 1.1
        ax1.set_xlim(-lim, lim)
        ax1.set_ylim(lim, -lim)
        if rms_px:
            t = np.linspace(0, 2 * np.pi, 100)
            ax1.plot(rms_px * np.cos(t), rms_px * np.sin(t), "k--", lw=0.8, label="RMS")
        _legend(ax1, fontsize=7, loc="upper right")
        dist = np.hypot(du, dv)
        ax2.hist(dist[~out], bins=30, color=COLORS[0], alpha=0.8, label="inlier")
        if out.any():
            ax2.hist(dist[out], bins=30, color="#d62728", alpha=0.8, label="outlier")
        if rms_px:
            ax2.axvline(rms_px, color="k", ls="--", lw=0.8, label=f"RMS {rms_px:.3g} px")
        _legend(ax2, fontsize=7)
    else:
        for ax in (ax1, ax2):
            ax.text(0.5, 0.5, "no residuals in the result", ha="center", va="center",
                    transform=ax.transAxes)
    ax1.set_aspect("equal", adjustable="box")
    ax1.set(title=f"{name}: residuals", xlabel="du (px)", ylabel="dv (px)")
    ax2.set(title="|residual|", xlabel="px", ylabel="points")
    w, h = size
    u, v = res["u"], res["v"]
    ax3.add_patch(_rect(-0.5, -0.5, w, h))
    if u.size:
        ax3.scatter(u, v, s=5, alpha=0.6, color=COLORS[2])
    ax3.set_xlim(-0.5 - 0.03 * w, w - 0.5 + 0.03 * w)
    ax3.set_ylim(h - 0.5 + 0.03 * h, -0.5 - 0.03 * h)
    ax3.set_aspect("equal", adjustable="box")
    ax3.set(title=f"coverage: {u.size} observed points", xlabel="u (px)", ylabel="v (px)")
    return to_image(fig, f"{name}: residuals and image coverage")


def _rect(x: float, y: float, w: float, h: float) -> Any:
    from matplotlib.patches import Rectangle

    return Rectangle((x, y), w, h, fill=False, ec="k", lw=1.0)


def top_view(prints: list[Footprint], raster: np.ndarray, extent: tuple[float, float, float, float],
             headings: dict[str, np.ndarray], boards: list[np.ndarray], height_m: float) -> Image:
    """Top view of the rig: footprints at the board height, overlap zones, cameras and boards.

    ``raster`` (ny, nx) footprint count per cell over ``extent`` (xmin, xmax, ymin, ymax) m;
    ``headings`` camera -> (2,) direction of the image's u axis on the floor; ``boards`` (4, 2) m each.
    """
    from matplotlib.colors import ListedColormap

    fig = new_figure(8.0, 7.0)
    ax = fig.subplots()
    if raster.max() >= 1:
        levels = int(raster.max())
        cmap = ListedColormap(["#ffffff", "#dbe9f6", "#9ecae1", "#4292c6", "#08519c", "#08306b"]
                              [: levels + 1])
        img = ax.imshow(raster, origin="lower", extent=extent, cmap=cmap, vmin=-0.5,
                        vmax=levels + 0.5, interpolation="nearest", alpha=0.85)
        bar = fig.colorbar(img, ax=ax, ticks=range(levels + 1), shrink=0.7)
        bar.set_label("cameras seeing the board plane")
    for i, f in enumerate(prints):
        col = COLORS[i % len(COLORS)]
        if len(f.outline):
            loop = np.vstack([f.outline, f.outline[:1]])
            ax.plot(loop[:, 0], loop[:, 1], color=col, lw=1.5, label=f.camera)
        ax.plot(f.centre[0], f.centre[1], "^", color=col, ms=9, mec="k")
        ax.annotate(f.camera, (f.centre[0], f.centre[1]), textcoords="offset points", xytext=(6, 6),
                    fontsize=8)
        hd = headings.get(f.camera)
        if hd is not None:
            ax.arrow(f.centre[0], f.centre[1], 0.15 * hd[0], 0.15 * hd[1], width=0.008, color=col)
    for b in boards:
        loop = np.vstack([b, b[:1]])
        ax.plot(loop[:, 0], loop[:, 1], color="#555555", lw=0.6, alpha=0.7)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(title=f"rig from above: footprints at z = {height_m:.3g} m, overlap, board poses (grey)",
           xlabel="x (m, reference frame)", ylabel="y (m)")
    ax.grid(alpha=0.3)
    if prints:
        _legend(ax, fontsize=7, loc="best")
    return to_image(fig, "top view of the rig")


def board_figure(tilt_deg: np.ndarray, height_m: np.ndarray, n_cams: np.ndarray) -> Image:
    """Board poses: tilt from horizontal (deg), height (m) and how many cameras saw each press."""
    fig = new_figure(12.0, 3.2)
    ax1, ax2, ax3 = fig.subplots(1, 3)
    ax1.hist(tilt_deg, bins=20, color=COLORS[4])
    ax1.set(title="board tilt from horizontal", xlabel="deg", ylabel="presses")
    ax2.hist(height_m, bins=20, color=COLORS[5])
    ax2.set(title="board height", xlabel="z (m)", ylabel="presses")
    if n_cams.size:
        ax3.hist(n_cams, bins=np.arange(0.5, max(int(n_cams.max()), 1) + 1.5, 1.0), color=COLORS[9])
    ax3.set(title="cameras per press", xlabel="cameras", ylabel="presses")
    return to_image(fig, "board poses")


def agreement_figure(spread_mm: np.ndarray, xy: np.ndarray, xy_spread: np.ndarray) -> Image:
    """Cross-camera agreement of localised points: spread histogram and where the points are.

    ``spread_mm`` (N,) for points seen by >= 2 cameras; ``xy`` (M, 2) m all points; ``xy_spread``
    (M,) spread per point (nan for single-camera points).
    """
    fig = new_figure(12.0, 4.0)
    ax1, ax2 = fig.subplots(1, 2)
    if spread_mm.size:
        ax1.hist(spread_mm, bins=30, color=COLORS[1])
        ax1.axvline(float(np.median(spread_mm)), color="k", ls="--", lw=0.8,
                    label=f"median {np.median(spread_mm):.3g} mm")
        _legend(ax1, fontsize=8)
    else:
        ax1.text(0.5, 0.5, "no point seen by two cameras", ha="center", va="center",
                 transform=ax1.transAxes)
    ax1.set(title="cross-camera spread", xlabel="mm", ylabel="points")
    single = ~np.isfinite(xy_spread)
    if xy.size:
        ax2.scatter(xy[single, 0], xy[single, 1], s=3, color="#bbbbbb", label="one camera")
        multi = ~single
        if multi.any():
            sc = ax2.scatter(xy[multi, 0], xy[multi, 1], s=5, c=xy_spread[multi], cmap="viridis")
            fig.colorbar(sc, ax=ax2, label="spread (mm)")
        _legend(ax2, fontsize=7)
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.set(title="localised points", xlabel="x (m)", ylabel="y (m)")
    return to_image(fig, "cross-camera agreement")


def trend_figure(name: str, labels: list[str], offset_mm: np.ndarray, sigma_mm: np.ndarray) -> Image:
    """One camera's position over the last nights relative to the newest calibration (after the
    rigid alignment of each night onto it): x, y, z offsets (K, 3) mm with 1-sigma bars (K, 3)."""
    fig = new_figure(6.0, 2.4)
    ax = fig.subplots()
    k = np.arange(len(labels))
    for j, axis in enumerate("xyz"):
        ax.errorbar(k + (j - 1) * 0.08, offset_mm[:, j], yerr=sigma_mm[:, j], fmt="o-", ms=3, lw=0.8,
                    capsize=2, color=COLORS[j], label=axis)
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xticks(k, labels, rotation=30, ha="right", fontsize=7)
    ax.set(title=f"{name}: position relative to the newest calibration", ylabel="mm")
    _legend(ax, fontsize=7, ncols=3)
    return to_image(fig, f"{name} position trend")
