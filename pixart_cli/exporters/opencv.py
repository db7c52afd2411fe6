"""``opencv``: one ``cv2.FileStorage`` YAML file per camera, ``<camera>.yaml``.

Fields: ``camera_name``, ``image_width``, ``image_height``, ``camera_matrix`` (3x3),
``distortion_coefficients`` (1x5: k1 k2 p1 p2 k3, OpenCV's order), ``R`` (3x3), ``rvec`` (3x1) and
``T`` (3x1, m): ``X_cam = R X_ref + T``, mapping reference-frame points into the camera frame as
``cv2.solvePnP`` returns them (the inverse of the result's ``T_ref_cam``); ``camera_position`` (3x1,
m) is the camera centre in the reference frame. Intrinsics of other models are fitted (radtan).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pixart_cli import geometry, io
from pixart_cli.exporters import base

if TYPE_CHECKING:
    from pixart_cli.models.result import Result

log = logging.getLogger(__name__)

EXTRINSICS_NOTE = ("X_cam = R * X_ref + T: R, T map reference-frame points into the camera frame, "
                   "as cv2.solvePnP returns them (the inverse of T_ref_cam)")


class OpenCVExporter(base.Exporter):
    """cv2.FileStorage YAML per camera."""

    name = "opencv"
    description = "cv2.FileStorage YAML per camera"

    def export(self, result: Result, out_dir: Path) -> list[Path]:
        import cv2

        written: list[Path] = []
        for cam in result.cameras:
            values, report = base.intrinsics_as(result, cam, "radtan", out_dir, written)
            fx, fy, cx, cy, k1, k2, p1, p2, k3 = values
            width, height = base.image_size(result, cam)
            T = base.T_cam_ref(cam)
            R = geometry.orthonormalize(T[:3, :3])
            rvec = geometry.matrix_to_rotvec(R)
            fs = cv2.FileStorage(f"{cam.name}.yaml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
            for line in base.header(result, self.name):
                fs.writeComment(line)
            fs.writeComment(base.fit_comment(report, cam, "radtan"))
            fs.writeComment(EXTRINSICS_NOTE)
            fs.write("camera_name", cam.name)
            fs.write("camera_id", -1 if cam.camera_id is None else int(cam.camera_id))
            fs.write("image_width", int(width))
            fs.write("image_height", int(height))
            fs.write("camera_matrix", np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]))
            fs.write("distortion_model", "plumb_bob")
            fs.write("distortion_coefficients", np.array([[k1, k2, p1, p2, k3]]))
            fs.write("extrinsics", EXTRINSICS_NOTE)
            fs.write("R", R)
            fs.write("rvec", rvec.reshape(3, 1))
            fs.write("T", T[:3, 3].reshape(3, 1))
            fs.write("camera_position", base.T_ref_cam(cam)[:3, 3].reshape(3, 1))
            fs.write("reference_frame", result.reference_frame)
            fs.write("source_model", cam.model)
            if report is not None:
                fs.write("fit_rms_px", report.rms_px)
                fs.write("fit_max_px", report.max_px)
            if cam.rms_px is not None:
                fs.write("rms_px", float(cam.rms_px))
            text = fs.releaseAndGetString()
            path = out_dir / f"{base.file_stem(cam.name)}.yaml"
            io.write_text_atomic(path, text)
            written.append(path)
        return written


EXPORTER = OpenCVExporter()
