"""``pixart report``: one self-contained HTML page about a calibration (docs/export_report.md).

:func:`render` returns the page as text: inline CSS, every plot an embedded
``data:image/png;base64`` URI, no script and no external resource, so the file can be mailed or
opened from anywhere. Sections: the verdict and why, the gates, the per-camera table (model, values
with sigma, RMS, observations), the warnings with their advice, how well the export formats' models
hold each camera, a top view of the rig (footprints on the board plane and their overlap, board
poses), per camera the residuals and the image coverage, the board poses, strongly correlated
parameters, and with localised points the cross-camera agreement.
"""

from __future__ import annotations

import html
import logging
import math
from collections import defaultdict
from typing import TYPE_CHECKING, Any

import numpy as np

from pixart_cli import __version__, progress
from pixart_cli.models.result import summary_figures

if TYPE_CHECKING:
    from pixart_cli.models.points import Points
    from pixart_cli.models.result import Result, ResultCamera
    from pixart_cli.models.sets import Sets
    from pixart_cli.report.plots import Image

log = logging.getLogger(__name__)

DEFAULT_BOARD = [[0, 0.12, 0], [0, 0, 0], [0.262, 0, 0], [0.262, 0.12, 0]]

CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',sans-serif;margin:24px auto;max-width:1240px;
color:#222;padding:0 16px}
h1{font-size:1.6em;margin-bottom:4px}h2{border-bottom:1px solid #ccc;padding-bottom:3px;margin-top:32px}
.verdict{padding:12px 16px;border-radius:6px;font-size:1.15em;margin:12px 0}
.accepted{background:#e3f4e3;border:1px solid #3a9a3a}.rejected{background:#fbe3e3;border:1px solid #c33}
table{border-collapse:collapse;margin:8px 0;font-size:0.9em}
th,td{border:1px solid #ccc;padding:3px 8px;text-align:left;vertical-align:top}
th{background:#f2f2f2}td.num{text-align:right;font-variant-numeric:tabular-nums}
.fail{color:#b00;font-weight:bold}.pass{color:#282}
.warn{background:#fff6df;border-left:4px solid #e0a800;padding:6px 12px;margin:8px 0}
.advice{color:#555}.muted{color:#777;font-size:0.85em}
img{display:block;margin:8px 0}td.vals,td.pos{white-space:nowrap}
"""


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


def _num(x: float | None, digits: int = 4) -> str:
    if x is None or not math.isfinite(x):
        return "&ndash;"
    return f"{x:.{digits}g}"


def _img(image: Image) -> str:
    return (f'<img src="{image.uri}" width="{image.width}" height="{image.height}" '
            f'alt="{_e(image.alt)}">')


def _table(header: list[str], rows: list[list[str]], num_cols: set[int] | None = None,
           classes: dict[int, str] | None = None) -> str:
    num_cols = num_cols or set()
    classes = classes or {}
    head = "".join(f"<th>{h}</th>" for h in header)

    def cell(i: int, c: str) -> str:
        cls = "num" if i in num_cols else classes.get(i)
        return f'<td class="{cls}">{c}</td>' if cls else f"<td>{c}</td>"

    body = "".join("<tr>" + "".join(cell(i, c) for i, c in enumerate(r)) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _values_with_sigma(cam: ResultCamera) -> str:
    names = cam.params or [f"p{i}" for i in range(len(cam.values))]
    parts = []
    for i, (n, v) in enumerate(zip(names, cam.values, strict=False)):
        s = cam.sigma[i] if i < len(cam.sigma) else None
        if n in cam.fixed:
            sig = " (fixed)"
        elif s is None:
            sig = ' <span class="fail">&plusmn; undetermined</span>'
        else:
            sig = f" &plusmn; {s:.2g}"
        parts.append(f"{_e(n)} = {v:.6g}{sig}")
    return "<br>".join(parts)


def _verdict(result: Result) -> str:
    v = result.verdict
    why = _e(v.reason) if v.reason else ""
    if v.status == "rejected" and not why:
        why = "failed gates: " + _e(", ".join(v.failed) or "unknown")
    rms = f"overall RMS {_num(result.rms_px)} px over {result.n_points} points"
    rms += "".join(f"; {_e(x)}" for x in [summary_figures(result)] if x)
    status = "ACCEPTED" if v.status == "accepted" else "REJECTED"
    return (f'<div class="verdict {v.status}" id="verdict"><b>{status}</b>'
            f"{': ' + why if why else ''}<br>{rms}; {len(result.cameras)} cameras; "
            f"solver {_e(result.convergence.status)} after {result.convergence.iterations} "
            f"iterations</div>")


def _gates(result: Result) -> str:
    if not result.verdict.gates:
        return "<p>No quality gate was checked.</p>"
    rows = [[_e(g.name), _e(g.camera or "rig"), _num(g.value), _num(g.threshold),
             '<span class="pass">pass</span>' if g.passed else '<span class="fail">FAIL</span>',
             _e(g.detail or "")] for g in result.verdict.gates]
    return _table(["gate", "camera", "value", "threshold", "", "detail"], rows, {2, 3})


def _observed(result: Result, sets: Sets | None) -> dict[str, dict[str, np.ndarray]]:
    """Per camera: residuals du, dv, outlier and observed u, v (residuals first, else the sets)."""
    names = {c.name for c in result.cameras}
    by_id = {c.camera_id: c.name for c in result.cameras if c.camera_id is not None}
    acc: dict[str, dict[str, list[Any]]] = {n: defaultdict(list) for n in names}
    for r in result.residuals or []:
        if r.camera in acc:
            a = acc[r.camera]
            a["du"].append(r.du)
            a["dv"].append(r.dv)
            a["outlier"].append(r.outlier)
            a["u"].append(r.u)
            a["v"].append(r.v)
    if sets is not None and result.residuals is None:
        for obs in sets.observations:
            name = obs.camera if obs.camera in names else by_id.get(obs.camera_id)
            if name is None:
                continue
            for p in obs.points:
                if p is not None:
                    acc[name]["u"].append(p[0])
                    acc[name]["v"].append(p[1])
    out = {}
    for n, a in acc.items():
        out[n] = {k: np.asarray(a.get(k, []), dtype=bool if k == "outlier" else float)
                  for k in ("du", "dv", "outlier", "u", "v")}
    return out


def _coverage_fraction(u: np.ndarray, v: np.ndarray, size: tuple[int, int], cells: tuple[int, int]
                       = (8, 6)) -> float:
    """Fraction of an 8 x 6 grid of image cells holding at least one observed point."""
    if not u.size:
        return 0.0
    w, h = size
    iu = np.clip((u / w * cells[0]).astype(int), 0, cells[0] - 1)
    iv = np.clip((v / h * cells[1]).astype(int), 0, cells[1] - 1)
    return len(set(zip(iu.tolist(), iv.tolist(), strict=True))) / (cells[0] * cells[1])


def _camera_table(result: Result, obs: dict[str, dict[str, np.ndarray]],
                  sizes: dict[str, tuple[int, int]]) -> str:
    rows = []
    for cam in result.cameras:
        o = obs[cam.name]
        pos = np.asarray(cam.T_ref_cam)[:3, 3]
        ps = cam.position_sigma_m
        pos_txt = "<br>".join(f"{axis} = {p:.4f}" + (f" &plusmn; {s:.2g}" if ps else "")
                              for axis, p, s in zip("xyz", pos, ps or [0, 0, 0], strict=True))
        rows.append([
            f"<b>{_e(cam.name)}</b>", _e("" if cam.camera_id is None else cam.camera_id),
            _e(cam.model), _values_with_sigma(cam), pos_txt, _num(cam.rms_px),
            str(cam.n_observations), str(cam.n_points), str(cam.n_outliers),
            f"{100 * _coverage_fraction(o['u'], o['v'], sizes[cam.name]):.0f} %"])
    return _table(["camera", "id", "model", "intrinsics &plusmn; sigma", "position (m) &plusmn; sigma",
                   "RMS (px)", "observations", "points", "outliers", "image coverage"],
                  rows, {1, 5, 6, 7, 8, 9}, {3: "vals", 4: "pos"})


def _fidelity(result: Result, sizes: dict[str, tuple[int, int]]) -> str:
    """How well the export formats' models hold each camera (the fits ``pixart export`` makes)."""
    from pixart_cli.cameras.fit import FISHEYE_SOURCE, exact_values, fit

    rows = []
    for cam in result.cameras:
        row = [f"<b>{_e(cam.name)}</b>", _e(cam.model)]
        for target in ("radtan", "pinhole"):
            if target == "radtan" and cam.model == FISHEYE_SOURCE:
                row.append("exact (fisheye / equidistant)")
                continue
            if exact_values(cam.model, list(cam.values), target) is not None:
                row.append("exact")
                continue
            try:
                rep = fit(cam.name, cam.model, list(cam.values), target, *sizes[cam.name])
                row.append(f"{rep.max_px:.3g} / {rep.rms_px:.3g}")
            except (KeyError, ValueError, ImportError) as exc:
                log.warning("camera %s: no %s fit (%s)", cam.name, target, exc)
                row.append("n/a")
        rows.append(row)
    return ("<p>Worst / RMS error (px) over the image of the models the export formats write: "
            "radtan for opencv and ros (kb is written exactly as OpenCV fisheye / ROS equidistant), "
            "pinhole for pixart-ros.</p>"
            + _table(["camera", "model", "radtan (opencv, ros)", "pinhole (pixart-ros)"], rows,
                     {2, 3}))


def _warnings(result: Result) -> str:
    if not result.warnings:
        return "<p>No warnings.</p>"
    out = []
    for w in result.warnings:
        cams = f" <span class='muted'>({_e(', '.join(w.cameras))})</span>" if w.cameras else ""
        advice = f"<div class='advice'>Advice: {_e(w.advice)}</div>" if w.advice else ""
        out.append(f"<div class='warn'><b>{_e(w.code)}</b>: {_e(w.message)}{cams}{advice}</div>")
    return "".join(out)


def _correlations(result: Result, limit: int = 12) -> str:
    corr = sorted(result.correlations, key=lambda c: -abs(c.r))
    rows = [[_e(c.a), _e(c.b), f"{c.r:+.3f}"] for c in corr[:limit]]
    more = (f"<p class='muted'>and {len(corr) - limit} more pairs with |r| &gt; 0.95 "
            "(result.json, correlations)</p>") if len(corr) > limit else ""
    return _table(["a", "b", "r"], rows, {2}) + more


def _board_points(result: Result) -> np.ndarray:
    for block in (result.job or {}).get("data", []):
        pts = (block.get("object") or {}).get("points") if isinstance(block, dict) else None
        if isinstance(pts, list) and len(pts) >= 3:
            try:
                return np.asarray(pts, dtype=float).reshape(-1, 3)
            except ValueError:
                continue
    return np.asarray(DEFAULT_BOARD, dtype=float)


def board_height(result: Result, points: Points | None, explicit: float | None) -> float:
    """Board plane height, m: given, else the job's floor constraint, else points', else 0.45."""
    from pixart_cli.report.footprint import DEFAULT_BOARD_HEIGHT_M

    if explicit is not None:
        return float(explicit)
    for tr in (result.job or {}).get("transformations", []):
        h = tr.get("height_m") if isinstance(tr, dict) else None
        if isinstance(h, (int, float)):
            return float(h)
    if points is not None and points.height_m is not None:
        return float(points.height_m)
    return DEFAULT_BOARD_HEIGHT_M


def _rig_section(result: Result, sizes: dict[str, tuple[int, int]], height_m: float) -> str:
    from pixart_cli.report import footprint, plots

    prints = footprint.footprints(result, height_m, sizes)
    raster, extent = footprint.coverage_raster(prints)
    cell = ((extent[1] - extent[0]) / max(raster.shape[1] - 1, 1)) * (
        (extent[3] - extent[2]) / max(raster.shape[0] - 1, 1))
    headings = {c.name: np.asarray(c.T_ref_cam)[:2, 0] for c in result.cameras}
    pts = _board_points(result)
    boards = []
    for bp in result.board_poses:
        T = np.asarray(bp.T_ref_board)
        boards.append((pts @ T[:3, :3].T + T[:3, 3])[:, :2])
    image = plots.top_view(prints, raster, extent, headings, boards, height_m)
    seen1 = float((raster >= 1).sum() * cell)
    seen2 = float((raster >= 2).sum() * cell)
    partial = [f.camera for f in prints if not f.complete]
    note = (f"<p class='muted'>Footprint outlines of {', '.join(map(_e, partial))} are partial: "
            "part of the image does not reach the plane.</p>") if partial else ""
    return (f"<p>Each camera's image border unprojected onto the board plane z = {height_m:.3g} m "
            f"(reference frame). Seen by at least one camera: {seen1:.2f} m&sup2;; by two or more "
            f"(overlap): {seen2:.2f} m&sup2;.</p>{note}{_img(image)}")


def _board_section(result: Result, sets: Sets | None) -> str:
    from pixart_cli.report import plots

    if not result.board_poses:
        return "<p>The result holds no board pose.</p>"
    T = np.asarray([bp.T_ref_board for bp in result.board_poses], dtype=float)
    tilt = np.degrees(np.arccos(np.clip(np.abs(T[:, 2, 2]), -1.0, 1.0)))
    height = T[:, 2, 3]
    per_press: dict[int, set[str]] = defaultdict(set)
    for r in result.residuals or []:
        per_press[r.press].add(r.camera)
    if not per_press and sets is not None:
        for p in sets.presses:
            per_press[p.press] = {str(c) for c in p.cameras}
    n_cams = np.asarray([len(v) for v in per_press.values()], dtype=float)
    image = plots.board_figure(tilt, height, n_cams)
    rows = [[str(len(T)), f"{np.median(tilt):.1f}", f"{(tilt > 10).mean() * 100:.0f} %",
             f"{height.min():.3f} &ndash; {height.max():.3f}"]]
    return (_table(["presses", "median tilt (deg)", "tilted > 10 deg", "height range (m)"], rows,
                   {0, 1, 2}) + _img(image))


def _agreement_section(points: Points) -> str:
    from pixart_cli.report import plots

    pts = points.points
    spread = np.asarray([p.spread_mm if p.spread_mm is not None else np.nan for p in pts], dtype=float)
    xy = np.asarray([p.xyz_m[:2] for p in pts], dtype=float).reshape(-1, 2)
    multi = spread[np.isfinite(spread)]
    groups: dict[str, list[float]] = defaultdict(list)
    for p in pts:
        if p.spread_mm is not None and len(p.cameras) >= 2:
            groups[" + ".join(sorted(p.cameras))].append(p.spread_mm)
    rows = [[_e(k), str(len(v)), f"{np.median(v):.3g}", f"{np.percentile(v, 95):.3g}",
             f"{max(v):.3g}"] for k, v in sorted(groups.items())]
    head = (f"<p>{len(pts)} localised points, {len(multi)} seen by two or more cameras"
            + (f": spread median {np.median(multi):.3g} mm, 95 % {np.percentile(multi, 95):.3g} mm, "
               f"max {multi.max():.3g} mm" if multi.size else "") + ".</p>")
    table = _table(["cameras", "points", "median spread (mm)", "95 % (mm)", "max (mm)"], rows,
                   {1, 2, 3, 4}) if rows else ""
    summ = ""
    scalars = [(k, v) for k, v in points.summary.items() if isinstance(v, (int, float, str, bool))]
    if scalars:
        summ = _table(["figure", "value"], [[_e(k), _e(v)] for k, v in scalars], {1})
    return head + table + summ + _img(plots.agreement_figure(multi, xy, spread))


def attach_residuals(result: Result, result_path: str) -> Result:
    """``result`` with its residual table loaded from ``residuals_file`` (beside ``result_path``)
    when it is not embedded; unchanged when there is no such file. A file that exists but does not
    parse, is not a regular file, leads out of the result's folder or is larger than
    io.MAX_REFERENCED_BYTES is InvalidInput naming it."""
    import os
    from pathlib import Path

    from pydantic import TypeAdapter, ValidationError

    from pixart_cli import io
    from pixart_cli.errors import InvalidInput
    from pixart_cli.models.result import Residual

    if result.residuals is not None or not result.residuals_file or result_path == "-":
        return result
    folder = Path(result_path).parent
    path = folder / result.residuals_file
    if not os.path.lexists(path):
        log.warning("%s: residuals_file %s not found; report without residuals", result_path, path)
        return result
    # beside the result only, a regular file, at most io.MAX_REFERENCED_BYTES (a symlink out, a
    # FIFO or /dev/zero under that name is refused, not read)
    path = io.referenced_file(result.residuals_file, folder, f"{io.display_name(result_path)}: residuals_file")
    try:
        rows = TypeAdapter(list[Residual]).validate_python(io.read_json(path))
    except ValidationError as exc:
        raise InvalidInput(io.validation_message(exc, str(path))) from None
    return result.model_copy(update={"residuals": rows, "residuals_file": None})


def _trend_section(trend: dict[str, list[tuple[str, list[float], list[float]]]]) -> str:
    from pixart_cli.report import plots

    parts = ["<p>Each camera's position on the last accepted nights, after aligning each night's "
             "rig onto this calibration (mm, 1-sigma bars: both nights' relative sigmas).</p>"]
    for name, rows in trend.items():
        labels = [r[0] for r in rows]
        off = np.array([r[1] for r in rows], dtype=float).reshape(-1, 3)
        sig = np.array([r[2] for r in rows], dtype=float).reshape(-1, 3)
        parts.append(_img(plots.trend_figure(name, labels, off, sig)))
    return "\n".join(parts)


def render(result: Result, sets: Sets | None = None, points: Points | None = None, *,
           board_height_m: float | None = None, title: str | None = None,
           trend: dict[str, list[tuple[str, list[float], list[float]]]] | None = None) -> str:
    """The report of ``result`` as one self-contained HTML page (text).

    ``sets`` gives image coverage when the result carries no residuals (and cameras per press);
    ``points`` (from ``pixart localize``) adds the cross-camera agreement. ``board_height_m``: plane of
    the footprints, m (default: the job's floor constraint, else the points' plane, else 0.45 m).
    ``trend`` (from ``pixart nightly``): camera -> [(night, offset xyz mm, sigma xyz mm)], one plot
    per camera of its position over the last nights.
    """
    from pixart_cli.models.result import image_size
    from pixart_cli.report import locmap, plots

    sizes = {c.name: image_size(result, c) for c in result.cameras}
    obs = _observed(result, sets)
    height = board_height(result, points, board_height_m)
    title = title or "pixart calibration report"
    created = f" {result.provenance.created_utc}" if result.provenance.created_utc else ""
    parts = [
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_e(title)}</title><style>{CSS}</style></head><body>",
        f"<h1>{_e(title)}</h1>",
        f"<p class='muted'>Calibrated{_e(created)} by {_e(result.provenance.tool)} "
        f"{_e(result.provenance.tool_version)}; reference frame: {_e(result.reference_frame)}; "
        f"report by pixart_cli {_e(__version__)}.</p>",
        _verdict(result), "<h2>Quality gates</h2>", _gates(result),
        "<h2 id='cameras'>Cameras</h2>", _camera_table(result, obs, sizes),
        "<h2 id='warnings'>Warnings</h2>", _warnings(result),
        "<h2 id='fidelity'>Export fidelity</h2>", _fidelity(result, sizes),
    ]
    loc = locmap.section(result)
    parts += ["<h2 id='localisation'>Localisation uncertainty</h2>", loc] if loc else []
    parts += ["<h2 id='rig'>Rig from above</h2>", _rig_section(result, sizes, height),
              "<h2 id='residuals'>Residuals and image coverage</h2>"]
    if result.residuals is None:
        where = f" (they are in {_e(result.residuals_file)})" if result.residuals_file else ""
        src = "the sets" if sets is not None else "nothing (pass the sets for coverage)"
        parts.append(f"<p>The result does not embed its residuals{where}; coverage from {src}.</p>")
    for cam in progress.iterate("report", result.cameras, total=len(result.cameras), unit="plots"):
        parts.append(f"<h3>{_e(cam.name)}</h3>")
        parts.append(_img(plots.camera_figure(cam.name, obs[cam.name], sizes[cam.name], cam.rms_px)))
    parts += ["<h2 id='boards'>Board poses</h2>", _board_section(result, sets)]
    if result.correlations:
        parts += ["<h2 id='correlations'>Strongly correlated parameters</h2>",
                  _correlations(result)]
    if points is not None:
        parts += ["<h2 id='agreement'>Cross-camera agreement</h2>", _agreement_section(points)]
    if trend:
        parts += ["<h2 id='trend'>Camera positions over the last nights</h2>", _trend_section(trend)]
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"
