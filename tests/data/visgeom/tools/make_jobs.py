"""Visgeom-style fisheye ir_data jobs with known truth (one EUCM/UCM/MEI camera, a planar grid of
points seen whole in every pose, Gaussian pixel noise). Writes <out>/<name>/{job.json, data.json,
truth.json}. Usage: python make_jobs.py OUT_DIR"""
import json
import sys
from pathlib import Path

import numpy as np

from pixart_cli import cameras, geometry

W, H = 1280, 960


def grid(rows, cols, size):
    i, j = np.mgrid[0:rows, 0:cols]
    return np.stack([j.ravel() * size, i.ravel() * size, np.zeros(rows * cols)], axis=1)


def poses(n, rng, X, model, values):
    """n board poses T_cam_board, board whole in the image, spread over the field."""
    m = cameras.get(model)
    out = []
    centre = X.mean(axis=0)
    while len(out) < n:
        ang = np.radians(rng.uniform(0, 60))     # direction of the board centre from the axis
        az = rng.uniform(0, 2 * np.pi)
        d = rng.uniform(0.35, 0.7)
        c = d * np.array([np.sin(ang) * np.cos(az), np.sin(ang) * np.sin(az), np.cos(ang)])
        # board facing the camera, tilted by up to 35 deg
        z = c / np.linalg.norm(c)
        tilt = geometry.rotvec_to_matrix(np.radians(rng.uniform(-35, 35, 3)))
        x = np.cross([0, 1, 0], z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.column_stack([x, y, z]) @ tilt
        t = c - R @ centre
        Xc = X @ R.T + t
        uv, ok = m.project(values, Xc)
        if ok.all() and (Xc[:, 2] > 0.05).all() and (uv[:, 0] > 5).all() and (uv[:, 0] < W - 5).all() \
                and (uv[:, 1] > 5).all() and (uv[:, 1] < H - 5).all():
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = t
            out.append((T, uv))
    return out


JOBS = {
    # name: (model, truth, start, rows, cols, size, n_poses, noise, seed)
    "eucm_7poses": ("eucm", [0.62, 1.05, 420.0, 418.0, 641.0, 478.0], [0.5, 1.0, 400.0, 400.0, 640.0, 480.0],
                    5, 6, 0.04, 7, 0.05, 11),
    "eucm_9poses_beta09": ("eucm", [0.58, 0.90, 380.0, 381.0, 636.0, 485.0], [0.5, 1.0, 400.0, 400.0, 640.0, 480.0],
                           5, 6, 0.04, 9, 0.05, 12),
    "eucm_7poses_beta12": ("eucm", [0.66, 1.2, 450.0, 449.0, 645.0, 470.0], [0.5, 1.0, 400.0, 400.0, 640.0, 480.0],
                           4, 5, 0.05, 7, 0.1, 13),
    "ucm_8poses": ("ucm", [0.95, 640.0, 641.0, 638.0, 482.0], [1.0, 620.0, 620.0, 640.0, 480.0],
                   5, 6, 0.04, 8, 0.05, 14),
}


def main(out):
    for name, (model, truth, start, rows, cols, size, n, noise, seed) in JOBS.items():
        rng = np.random.default_rng(seed)
        X = grid(rows, cols, size)
        ps = poses(n, rng, X, model, np.array(truth))
        frames = []
        for _T, uv in ps:
            uvn = uv + rng.normal(0, noise, uv.shape)
            frames.append([{"camera": "cam", "points": [[round(float(u), 5), round(float(v), 5)] for u, v in uvn]}])
        d = Path(out) / name
        d.mkdir(parents=True, exist_ok=True)
        job = {
            "transformations": [{"name": "xiBoard", "global": False, "constant": False, "prior": False}],
            "cameras": [{"name": "cam", "type": model, "constant": False, "value": start}],
            "data": [{"type": "ir_data", "camera": "cam", "transform_chain": [{"name": "xiBoard", "direct": True}],
                      "init": "xiBoard", "parameters": [],
                      "object": {"type": "checkboard", "points": X.tolist(), "corner_ul": 0,
                                 "corner_ur": cols - 1, "corner_bl": cols * (rows - 1), "corner_br": cols * rows - 1},
                      "image_width": W, "image_height": H, "data_file": "data.json"}],
        }
        (d / "job.json").write_text(json.dumps(job, indent=1) + "\n")
        (d / "data.json").write_text(json.dumps(frames) + "\n")
        truth_doc = {"model": model, "values": truth, "noise_px": noise, "seed": seed,
                     "T_cam_board": [geometry.format_transform(T, 6) for T, _ in ps]}
        (d / "truth.json").write_text(json.dumps(truth_doc, indent=1) + "\n")
        print(name, len(ps), "poses", len(X), "points")


if __name__ == "__main__":
    main(sys.argv[1])
