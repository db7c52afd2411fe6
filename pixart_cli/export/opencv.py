"""``opencv``: one ``cv2.FileStorage`` YAML file per camera, ``<camera>.yaml``.

Fields: ``camera_name``, ``image_width``, ``image_height``, ``camera_matrix`` (3x3),
``distortion_coefficients`` (1x5: k1 k2 p1 p2 k3, OpenCV's order), ``R`` (3x3), ``rvec`` (3x1) and
``T`` (3x1, m): ``X_cam = R X_ref + T``, mapping reference-frame points into the camera frame as
``cv2.solvePnP`` returns them (the inverse of the result's ``T_ref_cam``); ``camera_position`` (3x1,
m) is the camera centre in the reference frame. Intrinsics of other models are fitted (radtan).

A ``kb`` (Kannala-Brandt) camera is written exactly, in OpenCV's fisheye model: ``model: fisheye``,
``distortion_model: fisheye``, ``distortion_coefficients`` (1x4: k1 k2 k3 k4), to be used with the
``cv2.fisheye`` functions (``cv2.fisheye.projectPoints``, ``cv2.fisheye.undistortPoints``, ...);
no fit, no ``.fit.json``.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pixart_cli import geometry, io
from pixart_cli.export import base

if TYPE_CHECKING:
    from pixart_cli.models.result import Result

log = logging.getLogger(__name__)

EXTRINSICS_NOTE = ("X_cam = R * X_ref + T: R, T map reference-frame points into the camera frame, "
                   "as cv2.solvePnP returns them (the inverse of T_ref_cam)")
FISHEYE_NOTE = ("model: fisheye: camera_matrix and distortion_coefficients (k1 k2 k3 k4) are OpenCV's "
                "fisheye (Kannala-Brandt) model; use the cv2.fisheye functions "
                "(cv2.fisheye.projectPoints, cv2.fisheye.undistortPoints), not cv2.projectPoints")


class OpenCVExporter(base.Exporter):
    """cv2.FileStorage YAML per camera."""

    name = "opencv"
    description = "cv2.FileStorage YAML per camera"

    def export(self, result: Result, out_dir: Path) -> list[Path]:
        import cv2

        written: list[Path] = []
        for cam in result.cameras:
            fisheye = base.fisheye_values(cam)
            if fisheye is not None:
                values, report, target = fisheye, None, "fisheye"
                fx, fy, cx, cy = values[:4]
                dist = np.array([values[4:8]])
            else:
                values, report = base.intrinsics_as(result, cam, "radtan", out_dir, written)
                target = "radtan"
                fx, fy, cx, cy, k1, k2, p1, p2, k3 = values
                dist = np.array([[k1, k2, p1, p2, k3]])
            width, height = base.image_size(result, cam)
            T = base.T_cam_ref(cam)
            R = geometry.orthonormalize(T[:3, :3])
            rvec = geometry.matrix_to_rotvec(R)
            fs = cv2.FileStorage(f"{cam.name}.yaml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
            for line in base.header(result, self.name):
                fs.writeComment(line)
            fs.writeComment(base.fit_comment(report, cam, target))
            if fisheye is not None:
                fs.writeComment(FISHEYE_NOTE)
            fs.writeComment(EXTRINSICS_NOTE)
            fs.write("camera_name", cam.name)
            fs.write("camera_id", -1 if cam.camera_id is None else int(cam.camera_id))
            fs.write("image_width", int(width))
            fs.write("image_height", int(height))
            fs.write("camera_matrix", np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]))
            if fisheye is not None:
                fs.write("model", "fisheye")
                fs.write("model_note", FISHEYE_NOTE)
            fs.write("distortion_model", "fisheye" if fisheye is not None else "plumb_bob")
            fs.write("distortion_coefficients", dist)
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
