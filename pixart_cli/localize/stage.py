"""Where the cameras put each LED: ``localize.stage.run(source_path, calib, *, height_m) -> Points``.

Every observed LED (a capture sample or an averaged blink) is unprojected to a ray in the reference
frame (camera model ``unproject``, ``T_ref_cam`` from the calibration). Observations of different
cameras at the same time (the same blink: overlapping intervals; or capture samples within half a
sample period) are one LED: with one camera it is placed where its ray meets the plane
z = ``height_m``; with two or more it is triangulated (least-squares point closest to all rays).
For those, the cameras' disagreement is reported in mm: ``spread_mm`` is the largest closest-approach
distance between two cameras' rays (zero for a perfect calibration wherever the LED is), and
``plane_spread_mm`` the largest distance between their plane intersections (what the lab saw as
"four points for one LED"; zero only for an LED at ``height_m``).
"""

from __future__ import annotations

import logging
from collections import defaultdict
from dataclasses import dataclass
from typing import Any

import numpy as np

from pixart_cli import cameras, io, progress
from pixart_cli.errors import InvalidInput
from pixart_cli.formats.capture import (
    CaptureStatus,
    is_capture_header,
    iter_capture,
    iter_capture_source,
)
from pixart_cli.localize import sigma
from pixart_cli.models.base import InputFile
from pixart_cli.models.blinks import Blinks
from pixart_cli.models.points import LocalizedPoint, Points
from pixart_cli.models.result import Result

log = logging.getLogger(__name__)

DEFAULT_RATE_HZ = 100.0
POINTS_PER_SAMPLE = 4   # a PixArt reports at most 4 blobs per sample (slots 0-3)
SNIFF_BYTES = 8 << 20  # the first line read to tell a capture (header line) from a blinks file
ASSOC_RADIUS_M = 0.10  # rays of one LED pass closer than this to each other (loose calibrations too)


@dataclass
class Observations:
    """Flat table of LED observations: ``t`` (M,) s, ``t_end`` (M,) s, ``cam`` (M,) camera index
    into the calibration, ``uv`` (M, 2) px, ``group`` (M,) time-window id (same id = same time)."""

    t: np.ndarray
    t_end: np.ndarray
    cam: np.ndarray
    uv: np.ndarray
    group: np.ndarray


def _camera_index(calib: Result) -> dict[int, int]:
    return {c.camera_id: i for i, c in enumerate(calib.cameras) if c.camera_id is not None}


def read_capture_obs(path: str | Any, calib: Result, dropped: dict[str, int],
                     unknown: set[int] | None = None) -> Observations:
    """Points of a capture file (a path, or an input opened with :func:`pixart_cli.io.open_input`),
    grouped into windows of half a sample period. Camera ids the calibration lacks are added to
    ``unknown`` (their points are dropped)."""
    status = CaptureStatus()
    t_l, cid_l, x_l, y_l = [], [], [], []
    chunks = iter_capture(path, status) if isinstance(path, str) else iter_capture_source(path, status)
    for chunk in progress.capture_chunks("localize", chunks, status):
        t = np.asarray(chunk["t_s"], dtype=float)
        cid = np.array(chunk["camera_id"], dtype=float)
        for xs, ys in (("xa", "ya"), ("xb", "yb")):
            t_l.append(t)
            cid_l.append(cid)
            x_l.append(np.array(chunk[xs], dtype=float))
            y_l.append(np.array(chunk[ys], dtype=float))
    rate = DEFAULT_RATE_HZ
    if status.header is not None and status.header.rig is not None:
        rate = status.header.rig.sample_rate_hz
    if not t_l:
        return _empty()
    t, cid = np.concatenate(t_l), np.concatenate(cid_l)
    uv = np.stack([np.concatenate(x_l), np.concatenate(y_l)], axis=1)
    keep = np.isfinite(uv).all(axis=1) & np.isfinite(cid)
    t, cid, uv = t[keep], cid[keep].astype(int), uv[keep]
    cam = _map_cameras(cid, calib, dropped, unknown)
    ok = cam >= 0
    t, cam, uv = t[ok], cam[ok], uv[ok]
    order = np.argsort(t, kind="stable")
    t, cam, uv = t[order], cam[order], uv[order]
    group = _sweep(t, t + 0.5 / rate, start_based=True, cam=cam, repeat_s=0.25 / rate)
    return Observations(t, t.copy(), cam, uv, group)


def read_blink_obs(blinks: Blinks, calib: Result, dropped: dict[str, int],
                   unknown: set[int] | None = None) -> Observations:
    """Blinks as observations; blinks of different cameras whose intervals overlap share a group.
    Camera ids the calibration lacks are added to ``unknown`` (their blinks are dropped)."""
    if not blinks.blinks:
        return _empty()
    t0 = np.array([b.t_start_s for b in blinks.blinks])
    t1 = np.array([b.t_end_s for b in blinks.blinks])
    cid = np.array([b.camera_id for b in blinks.blinks])
    uv = np.array([[b.u, b.v] for b in blinks.blinks], dtype=float)
    cam = _map_cameras(cid, calib, dropped, unknown)
    ok = cam >= 0
    t0, t1, cam, uv = t0[ok], t1[ok], cam[ok], uv[ok]
    order = np.argsort(t0, kind="stable")
    t0, t1, cam, uv = t0[order], t1[order], cam[order], uv[order]
    return Observations(t0, t1, cam, uv, _sweep(t0, t1, start_based=False))


def _empty() -> Observations:
    z = np.zeros(0)
    return Observations(z, z, z.astype(int), np.zeros((0, 2)), z.astype(int))


def _map_cameras(cid: np.ndarray, calib: Result, dropped: dict[str, int],
                 unknown: set[int] | None = None) -> np.ndarray:
    """Calibration camera index per global camera id (-1: not in the calibration)."""
    index = _camera_index(calib)
    cam = np.array([index.get(int(c), -1) for c in cid], dtype=int)
    if (cam < 0).any():
        if unknown is not None:
            unknown.update(int(c) for c in np.unique(cid[cam < 0]))
        dropped["camera_not_in_calibration"] = dropped.get("camera_not_in_calibration", 0) + int(
            (cam < 0).sum())
    return cam


def _sweep(t0: np.ndarray, t1: np.ndarray, start_based: bool, cam: np.ndarray | None = None,
           repeat_s: float = 0.0) -> np.ndarray:
    """Group ids for sorted intervals. ``start_based``: a group spans [first start, first start's
    end) (capture windows) and a camera already in it more than ``repeat_s`` earlier starts a new
    one (its next sample), as does a camera that has already given the points of one sample
    (:data:`POINTS_PER_SAMPLE`: equal or stuck timestamps cannot make one window of the whole
    capture, whose association is quadratic); otherwise a group is a run of overlapping intervals
    (blinks)."""
    group = np.zeros(len(t0), dtype=int)
    g, end = -1, -np.inf
    first: dict[int, float] = {}
    count: dict[int, int] = {}
    for i in range(len(t0)):
        c = -1 if cam is None else int(cam[i])
        again = cam is not None and c in first and (t0[i] - first[c] > repeat_s
                                                    or count[c] >= POINTS_PER_SAMPLE)
        if t0[i] >= end or again:
            g += 1
            end = t1[i]
            first = {}
            count = {}
        elif not start_based:
            end = max(end, t1[i])
        if cam is not None:
            first.setdefault(c, float(t0[i]))
            count[c] = count.get(c, 0) + 1
        group[i] = g
    return group


def rays_of(calib: Result, obs: Observations, dropped: dict[str, int]
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference-frame rays: centres (M, 3) m, unit directions (M, 3), valid mask (M,)."""
    c = np.zeros((len(obs.t), 3))
    d = np.zeros((len(obs.t), 3))
    valid = np.zeros(len(obs.t), dtype=bool)
    for i, cam in enumerate(calib.cameras):
        sel = obs.cam == i
        if not sel.any():
            continue
        model = cameras.get(cam.model)
        rays, ok = model.unproject(np.asarray(cam.values, dtype=float), obs.uv[sel])
        T = np.asarray(cam.T_ref_cam, dtype=float)
        c[sel] = T[:3, 3]
        d[sel] = rays @ T[:3, :3].T
        valid[sel] = ok
    if (~valid).any():
        dropped["not_unprojectable"] = dropped.get("not_unprojectable", 0) + int((~valid).sum())
    return c, d, valid


def plane_hit(c: np.ndarray, d: np.ndarray, height_m: float) -> np.ndarray | None:
    """Where a ray meets z = height_m (None when parallel or behind the camera)."""
    if abs(d[2]) < 1e-9:
        return None
    s = (height_m - c[2]) / d[2]
    return c + s * d if s > 0 else None


def ray_distance(c1: np.ndarray, d1: np.ndarray, c2: np.ndarray, d2: np.ndarray) -> float:
    """Closest-approach distance between two lines (unit directions), m."""
    n = np.cross(d1, d2)
    nn = float(np.linalg.norm(n))
    w = c2 - c1
    if nn < 1e-9:
        return float(np.linalg.norm(w - (w @ d1) * d1))
    return abs(float(w @ n)) / nn


def triangulate(c: np.ndarray, d: np.ndarray) -> np.ndarray | None:
    """Least-squares point closest to rays ``c`` (K, 3), ``d`` (K, 3) unit (None if near parallel)."""
    A = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    M, b = A.sum(axis=0), np.einsum("kij,kj->i", A, c)
    if np.linalg.cond(M) > 1e6:
        return None
    return np.asarray(np.linalg.solve(M, b))


def _associate(idx: np.ndarray, cam: np.ndarray, c: np.ndarray, d: np.ndarray) -> list[list[int]]:
    """Split one time window's observations into LEDs (one observation per camera per LED)."""
    if len(set(cam[idx].tolist())) == len(idx):
        return [list(idx)]
    clusters: list[list[int]] = []
    for i in idx:
        best, best_d = None, ASSOC_RADIUS_M
        for k, cl in enumerate(clusters):
            if any(cam[j] == cam[i] for j in cl):
                continue
            dist = max(ray_distance(c[i], d[i], c[j], d[j]) for j in cl)
            if dist < best_d:
                best, best_d = k, dist
        if best is None:
            clusters.append([int(i)])
        else:
            clusters[best].append(int(i))
    return clusters


def _stats(values: list[float]) -> dict[str, Any]:
    if not values:
        return {"n": 0, "median": None, "p95": None, "max": None, "mean": None}
    a = np.asarray(values)
    return {"n": len(values), "median": round(float(np.median(a)), 3),
            "p95": round(float(np.percentile(a, 95)), 3), "max": round(float(a.max()), 3),
            "mean": round(float(a.mean()), 3)}


def read_observations(source_path: str, calib: Result, dropped: dict[str, int],
                      unknown: set[int] | None = None) -> tuple[str, Observations]:
    """("capture" | "blinks", the observations) of a capture or blinks file; camera ids the
    calibration lacks are added to ``unknown``."""
    name = io.display_name(source_path)
    with io.open_input(source_path) as src, io.gzip_errors(source_path):   # read once: a pipe works
        first = src.stream.readline(SNIFF_BYTES)
        src.unread(first)
        if is_capture_header(first):
            return "capture", read_capture_obs(src, calib, dropped, unknown)
        data = io.parse_json(src.read_all(json_text=True), name)
    if not (isinstance(data, dict) and data.get("schema_version") == "pixart.blinks/1"):
        raise InvalidInput(f"{name}: expected a capture file (JSON Lines with a header line) or a "
                           "blinks file (pixart.blinks/1)")
    return "blinks", read_blink_obs(io.validate(Blinks, data, name), calib, dropped, unknown)


def run(source_path: str, calib: Result, *, height_m: float = 0.45) -> Points:
    """Localise every LED observation of a capture or blinks file with a calibration.

    Cameras of the input that the calibration lacks are dropped with one warning naming their ids
    (listed in ``summary["unknown_camera_ids"]``): usually a calibration of another rig."""
    dropped: dict[str, int] = {}
    unknown: set[int] = set()
    kind, obs = read_observations(source_path, calib, dropped, unknown)
    if unknown:
        log.warning("%s: %d camera(s) not in the calibration, their points are dropped: "
                    "camera id %s (calibration has %s)", io.display_name(source_path),
                    len(unknown), ", ".join(map(str, sorted(unknown))),
                    ", ".join(map(str, sorted(_camera_index(calib)))) or "none")
    c, d, valid = rays_of(calib, obs, dropped)
    names = [cam.name for cam in calib.cameras]
    points: list[LocalizedPoint] = []
    pairs: dict[str, list[float]] = defaultdict(list)
    idx_all = np.flatnonzero(valid)
    bounds = np.flatnonzero(np.diff(obs.group[idx_all])) + 1
    for idx in np.split(idx_all, bounds) if len(idx_all) else []:
        for cl in _associate(idx, obs.cam, c, d):
            pt = _localize(cl, obs, c, d, names, height_m, pairs, dropped)
            if pt is not None:
                points.append(pt)
    sigma.add_sigmas(points, calib, height_m)
    summary = _summary(points, names, pairs, dropped)
    summary["sigma_mm"] = _stats([p.sigma_mm for p in points if p.sigma_mm is not None])
    summary["unknown_camera_ids"] = sorted(unknown)
    log.info("localized %d LEDs (%d triangulated), median spread %s mm", len(points),
             summary["n_triangulated"], summary["spread_mm"]["median"])
    return Points(schema_version="pixart.points/1", height_m=height_m, points=points, summary=summary,
                  source=InputFile.model_validate(io.input_file(source_path)), kind=kind)


def _summary(points: list[LocalizedPoint], names: list[str], pairs: dict[str, list[float]],
             dropped: dict[str, int]) -> dict[str, Any]:
    """The agreement statistics of ``Points.summary`` (documented on the model)."""
    per_cam: dict[str, dict[str, int]] = {n: {"points": 0, "shared": 0} for n in names}
    for pt in points:
        for n in pt.cameras:
            per_cam[n]["points"] += 1
            per_cam[n]["shared"] += len(pt.cameras) > 1
    return {
        "n_points": len(points),
        "n_plane": sum(p.method == "plane" for p in points),
        "n_triangulated": sum(p.method == "triangulated" for p in points),
        "spread_mm": _stats([p.spread_mm for p in points if p.spread_mm is not None]),
        "plane_spread_mm": _stats([p.plane_spread_mm for p in points
                                   if p.plane_spread_mm is not None]),
        "pairs": {k: {"n": len(v), "median_mm": round(float(np.median(v)), 3),
                      "p95_mm": round(float(np.percentile(v, 95)), 3),
                      "max_mm": round(float(np.max(v)), 3)} for k, v in sorted(pairs.items())},
        "cameras": per_cam,
        "dropped": dropped,
    }


def _localize(cl: list[int], obs: Observations, c: np.ndarray, d: np.ndarray, names: list[str],
              height_m: float, pairs: dict[str, list[float]], dropped: dict[str, int]
              ) -> LocalizedPoint | None:
    """One LED from the observations ``cl`` (one per camera)."""
    cl = sorted(cl, key=lambda j: names[obs.cam[j]])
    cams = [names[obs.cam[j]] for j in cl]
    t, t_end = float(obs.t[cl[0]]), float(max(obs.t_end[j] for j in cl))
    hits = {names[obs.cam[j]]: plane_hit(c[j], d[j], height_m) for j in cl}
    if len(cl) == 1:
        hit = hits[cams[0]]
        if hit is None:
            dropped["misses_plane"] = dropped.get("misses_plane", 0) + 1
            return None
        return LocalizedPoint(t_s=t, t_end_s=t_end, xyz_m=[round(float(x), 6) for x in hit],
                              cameras=cams, method="plane")
    X = triangulate(c[cl], d[cl])
    good = [h for h in hits.values() if h is not None]
    if X is None:
        if not good:
            dropped["misses_plane"] = dropped.get("misses_plane", 0) + 1
            return None
        X = np.mean(good, axis=0)
    spread = 0.0
    for a in range(len(cl)):
        for b in range(a + 1, len(cl)):
            dist = 1000.0 * ray_distance(c[cl[a]], d[cl[a]], c[cl[b]], d[cl[b]])
            pairs[f"{cams[a]}-{cams[b]}"].append(dist)
            spread = max(spread, dist)
    plane_spread = None
    if len(good) >= 2:
        g = np.asarray(good)
        plane_spread = 1000.0 * float(np.max(np.linalg.norm(g[:, None] - g[None], axis=2)))
    return LocalizedPoint(
        t_s=t, t_end_s=t_end, xyz_m=[round(float(x), 6) for x in X], cameras=cams,
        method="triangulated", spread_mm=round(spread, 3),
        plane_spread_mm=None if plane_spread is None else round(plane_spread, 3),
        plane_xyz_m={k: [round(float(x), 6) for x in v] for k, v in hits.items() if v is not None})
