"""``ros``: camera_info YAML per camera (camera_calibration_parsers layout) and the camera transforms.

Files:

- ``<camera>.yaml``: ``image_width``, ``image_height``, ``camera_name``, ``camera_matrix``,
  ``distortion_model: plumb_bob``, ``distortion_coefficients`` (k1 k2 t1 t2 k3),
  ``rectification_matrix`` (identity) and ``projection_matrix`` (``[K | 0]``), as
  ``camera_calibration_parsers`` reads and writes them. Non-radtan intrinsics are fitted, except
  ``kb`` (Kannala-Brandt), written exactly as ``distortion_model: equidistant`` with
  ``distortion_coefficients`` (1x4: k1 k2 k3 k4), the model ROS's image_geometry and OpenCV's
  ``cv2.fisheye`` use.
- ``transforms.launch``: a ROS launch file with one ``tf2_ros static_transform_publisher`` per
  camera, ``args="x y z qx qy qz qw world <camera>"``: the camera's pose in the reference frame
  (``T_ref_cam``); the camera frame is an optical frame (x right, y down, z forward).
- ``transforms.yaml``: the same transforms as plain YAML.
"""

from __future__ import annotations

import json
import logging
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pixart_cli import io
from pixart_cli.export import base

if TYPE_CHECKING:
    from pixart_cli.models.result import Result, ResultCamera

log = logging.getLogger(__name__)

PARENT_FRAME = "world"
"""tf frame id of the reference frame (the original pixart ROS package calls it ``world``)."""


def _matrix(name: str, rows: int, cols: int, data: list[float]) -> list[str]:
    return [f"{name}:", f"  rows: {rows}", f"  cols: {cols}", f"  data: {base.yaml_list(data)}"]


def camera_info_yaml(result: Result, cam: ResultCamera, values: list[float], comment: str,
                     distortion_model: str = "plumb_bob") -> str:
    """The camera_info YAML text of one camera with ``values`` ``[fx, fy, cx, cy, *D]``: radtan
    (9,) for ``plumb_bob`` (D = k1 k2 t1 t2 k3), kb (8,) for ``equidistant`` (D = k1 k2 k3 k4)."""
    fx, fy, cx, cy = values[:4]
    dist = [float(x) for x in values[4:]]
    expected = {"plumb_bob": 5, "equidistant": 4}[distortion_model]
    if len(dist) != expected:
        raise ValueError(f"camera {cam.name}: {distortion_model} needs {expected} coefficients, "
                         f"got {len(dist)}")
    width, height = base.image_size(result, cam)
    lines = [f"# {line}" for line in base.header(result, "ros")] + [f"# {comment}"]
    lines += [f"image_width: {width}", f"image_height: {height}", f"camera_name: {json.dumps(cam.name)}"]
    lines += _matrix("camera_matrix", 3, 3, [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0])
    lines.append(f"distortion_model: {distortion_model}")
    lines += _matrix("distortion_coefficients", 1, len(dist), dist)
    lines += _matrix("rectification_matrix", 3, 3, [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0])
    lines += _matrix("projection_matrix", 3, 4, [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0])
    return "\n".join(lines) + "\n"


def transforms(result: Result) -> list[tuple[str, list[float], list[float]]]:
    """Per camera: (child frame, translation [x, y, z] m, quaternion [qx, qy, qz, qw]) of T_ref_cam.

    The child frame is the camera name made safe (letters, digits, ``-_.``).
    """
    out = []
    for cam in result.cameras:
        T = base.T_ref_cam(cam)
        out.append((base.file_stem(cam.name), [float(x) for x in T[:3, 3]], base.quaternion_xyzw(T[:3, :3])))
    return out


def _comment(text: str) -> Any:
    # "--" may not appear inside an XML comment
    while "--" in text:
        text = text.replace("--", "- -")
    return ET.Comment(f" {text.rstrip('-')} ")


def launch_xml(result: Result) -> str:
    """ROS launch XML of static_transform_publisher nodes, one per camera."""
    root = ET.Element("launch")
    for line in base.header(result, "ros"):
        root.append(_comment(line))
    root.append(_comment(f"args: x y z qx qy qz qw {PARENT_FRAME} <camera>: the camera's pose "
                           "in the reference frame (T_ref_cam); camera frames are optical frames "
                           "(x right, y down, z forward)"))
    for child, t, q in transforms(result):
        args = " ".join(base.fmt_float(x) for x in [*t, *q]) + f" {PARENT_FRAME} {child}"
        ET.SubElement(root, "node", {"pkg": "tf2_ros", "type": "static_transform_publisher",
                                     "name": f"pixart_tf_{base.file_stem(child)}", "args": args})
    ET.indent(root)
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def transforms_yaml(result: Result) -> str:
    """The transforms as plain YAML: frame_id and a list of child frames with translation/rotation."""
    lines = [f"# {line}" for line in base.header(result, "ros")]
    lines.append("# each transform is the camera's pose in frame_id (T_ref_cam): "
                 "X_ref = R(rotation) X_cam + translation; m, unit quaternion")
    lines += [f"frame_id: {PARENT_FRAME}", "transforms:"]
    for child, t, q in transforms(result):
        lines += [f"  - child_frame_id: {json.dumps(child)}",
                  f"    translation: {{x: {t[0]!r}, y: {t[1]!r}, z: {t[2]!r}}}",
                  f"    rotation: {{x: {q[0]!r}, y: {q[1]!r}, z: {q[2]!r}, w: {q[3]!r}}}"]
    return "\n".join(lines) + "\n"


class ROSExporter(base.Exporter):
    """ROS camera_info per camera plus the tf transforms."""

    name = "ros"
    description = "ROS camera_info YAML per camera + transforms launch/YAML"

    def export(self, result: Result, out_dir: Path) -> list[Path]:
        written: list[Path] = []
        for cam in result.cameras:
            fisheye = base.fisheye_values(cam)
            if fisheye is not None:
                comment = (base.fit_comment(None, cam, "equidistant")
                           + "; D = k1 k2 k3 k4, Kannala-Brandt as cv2.fisheye uses it")
                text = camera_info_yaml(result, cam, fisheye, comment, "equidistant")
            else:
                values, report = base.intrinsics_as(result, cam, "radtan", out_dir, written)
                text = camera_info_yaml(result, cam, values, base.fit_comment(report, cam, "radtan"))
            path = out_dir / f"{base.file_stem(cam.name)}.yaml"
            io.write_text_atomic(path, text)
            written.append(path)
        for name, text in (("transforms.launch", launch_xml(result)),
                           ("transforms.yaml", transforms_yaml(result))):
            io.write_text_atomic(out_dir / name, text)
            written.append(out_dir / name)
        return written


EXPORTER = ROSExporter()
