"""Render fisheye (EUCM) checkerboard images with known truth (8 views, 1280x960, 6x8 inner corners of
3 cm; truth.json, truth_poses.npy) for images jobs. Usage: render.py OUT_DIR"""
import json
import sys
from pathlib import Path

import cv2
import numpy as np

from pixart_cli import cameras, geometry

W, H = 1280, 960
m = cameras.get("eucm")
vals = np.array([0.6, 1.05, 330.0, 330.0, 641.0, 478.0])
ROWS, COLS, SQ = 6, 8, 0.03   # inner corners; square 3 cm


def render(T_cam_board, ss=3):
    img = np.zeros((H, W))
    off = (np.arange(ss) + 0.5) / ss - 0.5
    R, t = T_cam_board[:3, :3], T_cam_board[:3, 3]
    n = R[:, 2]
    d0 = n @ t
    vv, uu = np.mgrid[0:H, 0:W]
    for du in off:
        for dv in off:
            uv = np.c_[(uu + du).ravel(), (vv + dv).ravel()]
            rays, ok = m.unproject(vals, uv)
            den = rays @ n
            s = np.where(np.abs(den) > 1e-9, d0 / np.where(np.abs(den) > 1e-9, den, 1), -1)
            P = rays * s[:, None]
            B = (P - t) @ R            # board coords
            i = np.floor(B[:, 0] / SQ) + 1
            j = np.floor(B[:, 1] / SQ) + 1
            inside = ok & (s > 0) & (i >= 0) & (i <= COLS) & (j >= 0) & (j <= ROWS)
            col = np.where(inside, np.where((i + j) % 2 == 0, 0.1, 0.9), 0.5)
            img += col.reshape(H, W)
    img /= ss * ss
    return img


def main(out):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(7)
    i, j = np.mgrid[0:ROWS, 0:COLS]
    X = np.stack([j.ravel() * SQ, i.ravel() * SQ, np.zeros(ROWS * COLS)], 1)
    poses = []
    k = 0
    while k < 8:
        ang = np.radians(rng.uniform(0, 55))
        az = rng.uniform(0, 2 * np.pi)
        dist = rng.uniform(0.25, 0.6)
        c = dist * np.array([np.sin(ang) * np.cos(az), np.sin(ang) * np.sin(az), np.cos(ang)])
        z = c / np.linalg.norm(c)
        x = np.cross([0, 1, 0], z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        Rm = np.column_stack([x, y, z]) @ geometry.rotvec_to_matrix(np.radians(rng.uniform(-30, 30, 3)))
        T = np.eye(4)
        T[:3, :3] = Rm
        T[:3, 3] = c - Rm @ X.mean(0)
        uv, ok = m.project(vals, geometry.transform(T, X))
        if not (ok.all() and (uv[:, 0] > 40).all() and (uv[:, 0] < W - 40).all() and (uv[:, 1] > 40).all() and (uv[:, 1] < H - 40).all()):
            continue
        img = render(T)
        noisy = np.clip(img * 255 + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)
        cv2.imwrite(str(out / f"img_{k:02d}.png"), noisy)
        poses.append(T)
        k += 1
    np.save(out / "truth_poses.npy", np.array(poses))
    json.dump({"values": vals.tolist(), "rows": ROWS, "cols": COLS, "size": SQ}, open(out / "truth.json", "w"))


if __name__ == "__main__":
    main(sys.argv[1])
