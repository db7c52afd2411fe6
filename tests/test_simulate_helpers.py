"""Shared helpers of the simulator tests (no tests here): a tiny candump parser and truth lookups."""

from __future__ import annotations

import gzip
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pixart_cli import cameras, protocol
from pixart_cli.models.truth import Truth

LINE = re.compile(r"^\((\d+)\.(\d{6})\) (\S+) ([0-9A-F]{3})#([0-9A-F]*)( [RT])?$")


@dataclass
class Log:
    """A parsed candump -L file: t_us (N,), can_id (N,), coords (N, 4) x_a y_a x_b y_b, channel."""

    t_us: np.ndarray
    can_id: np.ndarray
    coords: np.ndarray
    channels: set[str]


def parse_candump(path: Path) -> Log:
    """Parse with a regex per line (independent of the simulator's writer); DLC must be 8."""
    raw = path.read_bytes()
    if raw[:2] == b"\x1f\x8b":
        raw = gzip.decompress(raw)
    t, ids, data, chans = [], [], [], set()
    for n, line in enumerate(raw.decode("ascii").splitlines(), start=1):
        m = LINE.match(line)
        assert m, f"line {n} is not a candump -L line: {line!r}"
        assert len(m.group(5)) == 16, f"line {n}: DLC != 8"
        t.append(int(m.group(1)) * 1_000_000 + int(m.group(2)))
        ids.append(int(m.group(4), 16))
        data.append(bytes.fromhex(m.group(5)))
        chans.add(m.group(3))
    payload = np.frombuffer(b"".join(data), dtype=np.uint8).reshape(-1, 8)
    return Log(np.array(t, dtype=np.int64), np.array(ids, dtype=np.int64),
               protocol.decode_payloads(payload), chans)


def points(log: Log, base_id: int) -> dict[str, np.ndarray]:
    """Every present point (y != 1023) of a log: t_us, camera, slot, x, y (each (M,))."""
    cam, first_slot, ok = protocol.decode_ids(log.can_id, base_id)
    assert ok.all()
    rows = []
    for j in range(2):
        x, y = log.coords[:, 2 * j], log.coords[:, 2 * j + 1]
        present = ~np.asarray(protocol.is_absent(x, y, "y1023"))
        rows.append((log.t_us[present], cam[present], first_slot[present] + j, x[present], y[present]))
    return {k: np.concatenate([r[i] for r in rows]) for i, k in enumerate(("t_us", "cam", "slot", "x", "y"))}


def project_truth(truth: Truth, camera_id: int, T_ref_board: np.ndarray,
                  points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project board points through the true camera with the registry's model (N, 2) and mask."""
    cam = next(c for c in truth.cameras if c.camera_id == camera_id)
    T = np.array(cam.T_ref_cam)
    X_ref = points_m @ T_ref_board[:3, :3].T + T_ref_board[:3, 3]
    X_cam = (X_ref - T[:3, 3]) @ T[:3, :3]
    return cameras.get(cam.model).project(cam.values, X_cam)


def led_at(truth: Truth, t_us: np.ndarray, camera_id: int, tol_s: float = 0.0
           ) -> tuple[np.ndarray, np.ndarray]:
    """(press index, LED index) whose on window contains each sample time (minus the camera's
    latency), -1 where none. ``tol_s`` widens the windows."""
    cam = next(c for c in truth.cameras if c.camera_id == camera_id)
    t = t_us / 1e6 - (cam.latency_s or 0.0)
    press = np.full(t.shape, -1)
    led = np.full(t.shape, -1)
    for p in truth.presses:
        assert p.led_on_s is not None and p.led_off_s is not None
        for k, (a, b) in enumerate(zip(p.led_on_s, p.led_off_s, strict=True)):
            inside = (t >= a - tol_s) & (t < b + tol_s)
            press[inside], led[inside] = p.index, k
    return press, led


def residuals(log: Log, truth: Truth, points_m: np.ndarray, base_id: int
              ) -> tuple[np.ndarray, dict[tuple[int, int, int], int]]:
    """For a fault-free run: logged minus truth-projected pixels (M, 2) of every logged point, and
    the logged sample count per (press, camera id, LED). Asserts every point is in an LED window
    (blink timing) and in slot 0."""
    pts = points(log, base_id)
    res, counts = [], {}
    for cam in truth.cameras:
        sel = pts["cam"] == cam.camera_id
        press, led = led_at(truth, pts["t_us"][sel], cam.camera_id)
        assert (press >= 0).all(), f"camera {cam.camera_id}: point outside every LED on window"
        assert (pts["slot"][sel] == 0).all()  # one blob at a time takes the lowest slot
        for p, k in set(zip(press.tolist(), led.tolist(), strict=True)):
            m = (press == p) & (led == k)
            uv, ok = project_truth(truth, cam.camera_id, np.array(truth.presses[p].T_ref_board),
                                   points_m[k:k + 1])
            assert ok[0]
            xy = np.stack([pts["x"][sel][m], pts["y"][sel][m]], axis=1)
            res.append(xy - uv[0])
            counts[(p, cam.camera_id, k)] = int(m.sum())
    return np.concatenate(res), counts
