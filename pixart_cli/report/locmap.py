"""The report's localisation section: result.json's ``extra.localisation`` table and a map of the
predicted single-camera sigma over the floor (docs/plan.md): per grid point the best camera that
sees it (fused) at the first height, the cameras' footprints outlined by where they see."""

from __future__ import annotations

import html

import numpy as np

from pixart_cli.models.result import Result
from pixart_cli.report import plots
from pixart_cli.solver import locsigma as ls


def _fmt(v: object) -> str:
    return "-" if v is None else f"{float(v):.3g}"  # type: ignore[arg-type]


def section(result: Result) -> str:
    """HTML of the section ('' without a localisation table)."""
    loc = (result.extra or {}).get("localisation")
    if not isinstance(loc, dict) or not loc.get("heights"):
        return ""
    rows = []
    for h in loc["heights"]:
        for key, label in (("calib_single", "one camera, calibration"), ("total_single", "one camera, with blink noise"),
                           ("calib_pair", "best pair, calibration")):
            s = h.get(key) or {}
            rows.append(f"<tr><td>{h['height_m']:g}</td><td>{label}</td><td class='num'>{_fmt(s.get('p50_mm'))}</td>"
                        f"<td class='num'>{_fmt(s.get('p95_mm'))}</td><td class='num'>{_fmt(s.get('max_mm'))}</td></tr>")
    frame = loc.get("frame") or {}
    fs = ", ".join(f"{k} {v:.3g}" for k, v in (frame.get("sigma") or {}).items())
    parts = [f"<p>Predicted RMS horizontal error of an LED at each height, mm, relative to the "
             f"{html.escape(str(frame.get('kind', '')))} frame (x, y and yaw alignment removed); the "
             f"frame itself: {html.escape(fs)} ({html.escape(str(frame.get('sigma_units', '')))}). "
             f"Blink noise {loc.get('noise_px', 0):.3g} px.</p>",
             "<table><tr><th>height m</th><th>localised by</th><th>p50</th><th>p95</th><th>max</th></tr>",
             *rows, "</table>"]
    by = {c.name: c for c in result.cameras}
    try:
        cams = [ls.LocCamera(c["name"], by[c["name"]].model, np.asarray(by[c["name"]].values, dtype=float),
                             np.asarray(by[c["name"]].T_ref_cam, dtype=float), by[c["name"]].image_width or 1024,
                             by[c["name"]].image_height or 768) for c in loc["cameras"]]
        C = np.asarray(loc["covariance"], dtype=float)
    except (KeyError, ValueError):
        return "\n".join(parts)
    h0 = float(loc["heights"][0]["height_m"])
    hm = ls.height_map(cams, C, h0, float(loc.get("grid_step_m", 0.05)), 0.0, pairs=False)
    fused = np.nanmin(np.where(np.isfinite(hm.single), hm.single, np.inf), axis=0)
    ok = np.isfinite(fused)
    fig = plots.new_figure(6.5, 5.5)
    ax = fig.add_subplot(1, 1, 1)
    sc = ax.scatter(hm.grid[ok, 0], hm.grid[ok, 1], c=fused[ok], s=10, marker="s", cmap="viridis")
    fig.colorbar(sc, ax=ax, label=f"sigma at {h0:g} m, mm (best camera)")
    for i, c in enumerate(cams):
        seen = np.isfinite(hm.single[i])
        if seen.any():
            ax.scatter(hm.grid[seen, 0], hm.grid[seen, 1], s=1, color=plots.COLORS[i % len(plots.COLORS)], alpha=0.15)
        ax.plot(c.T[0, 3], c.T[1, 3], "k+", ms=9)
        ax.annotate(c.name, (c.T[0, 3], c.T[1, 3]), fontsize=7)
    ax.set(xlabel="x, m", ylabel="y, m", aspect="equal", title="predicted localisation sigma over the floor")
    img = plots.to_image(fig, "predicted localisation sigma map")
    parts.append(f'<img src="{img.uri}" width="{img.width}" height="{img.height}" alt="{html.escape(img.alt)}">')
    return "\n".join(parts)
