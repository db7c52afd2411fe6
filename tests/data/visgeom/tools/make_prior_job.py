"""A job where a transformation_prior near pi competes with data: known (constant) board poses in
the reference frame, one EUCM camera (constant intrinsics) looking down (rotation ~pi about x),
its pose T_cam_ref with a prior off the truth by a few cm / deg. Usage: make_prior_job.py OUT [stiff_t stiff_r]"""
import json
import sys
from pathlib import Path

import numpy as np

from pixart_cli import cameras, geometry

out = Path(sys.argv[1])
out.mkdir(parents=True, exist_ok=True)
st = float(sys.argv[2]) if len(sys.argv) > 2 else 300.0
sr = float(sys.argv[3]) if len(sys.argv) > 3 else 300.0
seed = int(sys.argv[4]) if len(sys.argv) > 4 else 5
rng = np.random.default_rng(seed)
model, vals = "eucm", np.array([0.6, 1.0, 420.0, 420.0, 640.0, 480.0])
m = cameras.get(model)
# camera in ref: at (0.1, -0.05, 1.2), looking down (z_cam = -z_ref): R_ref_cam = Rx(pi) then yaw
R_ref_cam = geometry.rotvec_to_matrix([0, 0, 0.3]) @ geometry.rotvec_to_matrix([np.pi, 0, 0])
T_ref_cam = np.eye(4)
T_ref_cam[:3, :3] = R_ref_cam
T_ref_cam[:3, 3] = [0.1, -0.05, 1.2]
T_cam_ref = geometry.invert(T_ref_cam)
i, j = np.mgrid[0:4, 0:5]
X = np.stack([j.ravel() * 0.05, i.ravel() * 0.05, np.zeros(20)], axis=1)
boards, frames = [], []
while len(boards) < 6:
    T = np.eye(4)
    T[:3, :3] = geometry.rotvec_to_matrix(np.radians(rng.uniform(-30, 30, 3)))
    T[:3, 3] = [rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), rng.uniform(0.0, 0.5)]
    Xc = geometry.transform(T_cam_ref @ T, X)
    uv, ok = m.project(vals, Xc)
    if ok.all() and (uv[:, 0] > 5).all() and (uv[:, 0] < 1275).all() and (uv[:, 1] > 5).all() and (uv[:, 1] < 955).all():
        boards.append(T)
        frames.append([{"camera": "cam", "points": (uv + rng.normal(0, 0.3, uv.shape)).round(5).tolist()}])
# the prior: truth perturbed by ~3 cm and ~2 deg
prior = geometry.format_transform(T_cam_ref, 6)
pr = np.array(prior[3:])
dR = geometry.rotvec_to_matrix(np.radians([1.5, -1.2, 0.8]))
prior_T = T_cam_ref.copy()
prior_T[:3, :3] = dR @ T_cam_ref[:3, :3]
prior_T[:3, 3] += [0.03, -0.02, 0.025]
pv = geometry.format_transform(prior_T, 6)
job = {
    "transformations": [
        {"name": "xiCam", "global": True, "constant": False, "prior": True, "value": pv},
        {"name": "xiBoard", "global": False, "constant": True, "prior": True,
         "value": [geometry.format_transform(T, 6) for T in boards]}],
    "cameras": [{"name": "cam", "type": model, "constant": True, "value": vals.tolist()}],
    "data": [
        {"type": "transformation_prior", "transform": "xiCam", "stiffness": [st, st, st, sr, sr, sr]},
        {"type": "ir_data", "camera": "cam", "transform_chain": [{"name": "xiCam", "direct": True}, {"name": "xiBoard", "direct": True}],
         "init": "none", "parameters": [],
         "object": {"type": "checkboard", "points": X.tolist(), "corner_ul": 0, "corner_ur": 4, "corner_bl": 15, "corner_br": 19},
         "image_width": 1280, "image_height": 960, "data_file": "data.json"}]}
(out / "job.json").write_text(json.dumps(job, indent=1) + "\n")
(out / "data.json").write_text(json.dumps(frames) + "\n")
(out / "truth.json").write_text(json.dumps({"T_cam_ref": geometry.format_transform(T_cam_ref, 6),
                                            "prior": pv, "prior_rotvec_norm": float(np.linalg.norm(pv[3:]))}, indent=1) + "\n")
print("prior", pv, np.linalg.norm(pv[3:]))
