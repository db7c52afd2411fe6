"""``pixart-ros``: the per-camera yaml of the original pixart ROS package (``calib/NN.yaml``).

The package's ``pixart_camera_node`` loads ``id``, ``x``, ``y``, ``z`` (m), ``roll``, ``pitch``,
``yaw`` (rad; it builds ``R = Rx(roll) Ry(pitch) Rz(yaw)``, camera to world), ``f_u``, ``f_v``,
``u0``, ``v0`` and ``gamma`` (skew) and localises a pixel as the intersection of the pinhole ray
``R K^-1 [u, v, 1]`` from ``(x, y, z)`` with the plane ``z = robot_height``. The pinhole is fitted to
the calibrated model over the image (its error in ``<NN>.fit.json``) unless the model is a pinhole.

Files are named by the camera id, two digits (``00.yaml``; the camera's index when the result has no
id). Extensions the node ignores: ``name``, ``position`` (m), ``quaternion`` ([qx, qy, qz, qw] of
R_world_cam), ``rotation_vector`` (rad), ``T_world_cam`` (4x4), and the calibrated model.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import TYPE_CHECKING

from pixart_cli import geometry, io
from pixart_cli.export import base

if TYPE_CHECKING:
    from pixart_cli.models.result import Result

log = logging.getLogger(__name__)


class PixartROSExporter(base.Exporter):
    """calib/NN.yaml per camera for the pixart ROS package."""

    name = "pixart-ros"
    description = "pixart ROS package calib/NN.yaml per camera"

    def export(self, result: Result, out_dir: Path) -> list[Path]:
        written: list[Path] = []
        for index, cam in enumerate(result.cameras):
            cam_id = index if cam.camera_id is None else cam.camera_id
            stem = f"{cam_id:02d}"
            values, report = base.intrinsics_as(result, cam, "pinhole", out_dir, written, stem)
            fu, fv, u0, v0 = values
            T = base.T_ref_cam(cam)
            R = geometry.orthonormalize(T[:3, :3])
            roll, pitch, yaw = geometry.matrix_to_rpy(R)  # R = Rx(roll) Ry(pitch) Rz(yaw)
            x, y, z = (float(c) for c in T[:3, 3])
            comment = base.fit_comment(report, cam, "pinhole", stem)
            lines = [f"# {line}" for line in base.header(result, self.name)]
            lines += [f"# camera {cam.name}", f"# {comment}", f"id: {cam_id}", "",
                      "# Meters: camera position in the world (reference) frame",
                      f"x: {x!r}", f"y: {y!r}", f"z: {z!r}", "",
                      "# Radians: R_world_cam = Rx(roll) * Ry(pitch) * Rz(yaw), as pixart_camera_node",
                      f"roll: {roll!r}", f"pitch: {pitch!r}", f"yaw: {yaw!r}", "",
                      "# Intrinsic parameters (pinhole, px)",
                      f"f_u: {fu!r}", f"f_v: {fv!r}", f"u0: {u0!r}", f"v0: {v0!r}", "gamma: 0.0", "",
                      "# Full pose (pixart_cli extension; ignored by pixart_camera_node)",
                      f"name: {json.dumps(cam.name)}",
                      f"position: {base.yaml_list(T[:3, 3])}",
                      f"quaternion: {base.yaml_list(base.quaternion_xyzw(R))}  # [qx, qy, qz, qw]",
                      f"rotation_vector: {base.yaml_list(base.rotation_vector(R))}",
                      "T_world_cam: [" + ", ".join(base.yaml_list(row) for row in T.tolist()) + "]",
                      f"model: {cam.model}",
                      f"model_values: {base.yaml_list(cam.values)}"]
            if report is not None:
                lines += [f"fit_rms_px: {report.rms_px!r}", f"fit_max_px: {report.max_px!r}"]
            path = out_dir / f"{stem}.yaml"
            io.write_text_atomic(path, "\n".join(lines) + "\n")
            written.append(path)
        return written


EXPORTER = PixartROSExporter()
