"""``pixart report``: the page parses, is self-contained, and says what the result says."""

from __future__ import annotations

import base64
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from pixart_cli import io
from pixart_cli.models.points import Points
from pixart_cli.models.result import Result
from pixart_cli.models.sets import Sets
from pixart_cli.report import stage as report
from tests.conftest import run_cli
from tests.result_factory import make_result


class Collector(HTMLParser):
    """Every start tag with its attributes, the text, and the <style> contents."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.text: list[str] = []
        self.style: list[str] = []
        self.stack: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))
        if tag not in ("img", "br", "meta"):
            self.stack.append(tag)

    def handle_endtag(self, tag: str) -> None:
        assert self.stack and self.stack[-1] == tag, f"unbalanced </{tag}> after {self.stack[-3:]}"
        self.stack.pop()

    def handle_data(self, data: str) -> None:
        (self.style if self.stack and self.stack[-1] == "style" else self.text).append(data)


def parse(page: str) -> Collector:
    c = Collector()
    c.feed(page)
    c.close()
    assert c.stack == [], f"unclosed tags {c.stack}"
    return c


def check_self_contained(c: Collector) -> list[tuple[int, int]]:
    """No external resource; every image a valid embedded PNG of its declared size."""
    sizes = []
    for tag, attrs in c.tags:
        assert tag not in ("script", "link", "iframe", "object", "embed", "base")
        for key in ("src", "href", "srcset", "poster", "data"):
            val = attrs.get(key)
            if val is not None:
                assert val.startswith(("data:", "#")), f"<{tag} {key}={val[:60]}>"
        if tag == "img":
            src = attrs["src"] or ""
            assert src.startswith("data:image/png;base64,")
            png = base64.b64decode(src.split(",", 1)[1], validate=True)
            assert png[:8] == b"\x89PNG\r\n\x1a\n"
            w, h = int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")
            assert (str(w), str(h)) == (attrs["width"], attrs["height"])
            sizes.append((w, h))
    css = "".join(c.style)
    assert "url(" not in css and "@import" not in css
    return sizes


def test_report_accepted_with_residuals() -> None:
    result = make_result(("eucm", "radtan", "pinhole", "eucm"), n_presses=40)
    page = report.render(result)
    c = parse(page)
    sizes = check_self_contained(c)
    text = " ".join(c.text)
    assert "ACCEPTED" in text and "REJECTED" not in text
    for cam in result.cameras:
        assert cam.name in text
        assert f"{cam.rms_px:.4g}" in text
    assert "undetermined" in text  # eucm beta has sigma null
    assert result.warnings[0].advice in text
    # one residual/coverage figure per camera, plus the top view and the board poses
    assert len(sizes) == len(result.cameras) + 2
    assert all(w > 300 and h > 200 for w, h in sizes)
    assert re.search(r"overlap\): \d+\.\d\d m", text)
    assert "Cross-camera agreement" not in text
    # export fidelity: radtan and pinhole cameras are exact in the formats that hold them
    fid = page.split("id='fidelity'")[1].split("<h2")[0]
    assert fid.count(">exact<") == 3 and fid.count("n/a") == 0


def test_report_rejected_with_sets_and_points() -> None:
    result = make_result(("radtan", "radtan"), status="rejected", with_residuals=False)
    obs = [{"press": k, "camera_id": 0, "camera": "cam00",
            "points": [[100.0 + 10 * k, 200.0], None, [300.0, 400.0], [50.0, 60.0]],
            "stderr_px": [0.1, None, 0.1, 0.1], "complete": False} for k in range(5)]
    sets = Sets.model_validate({"schema_version": "pixart.sets/1", "observations": obs,
                                "presses": [{"press": k, "session": "s", "t_start_s": float(k),
                                             "cameras": [0]} for k in range(5)]})
    rng = np.random.default_rng(0)
    pts = [{"t_s": float(i), "xyz_m": [float(rng.uniform(0, 1)), float(rng.uniform(0, 1)), 0.45],
            "cameras": ["cam00", "cam01"] if i % 2 else ["cam00"],
            "method": "triangulated" if i % 2 else "plane",
            "spread_mm": float(rng.uniform(1, 9)) if i % 2 else None} for i in range(40)]
    points = Points.model_validate({"schema_version": "pixart.points/1", "height_m": 0.45,
                                    "points": pts, "summary": {"n_points": 40}})
    page = report.render(result, sets, points)
    c = parse(page)
    check_self_contained(c)
    text = " ".join(c.text)
    assert "REJECTED" in text and "rms above 1.0 px" in text and "FAIL" in text
    assert "does not embed its residuals" in text and "coverage from the sets" in text
    obs = report._observed(result, sets)  # coverage comes from the sets' points (15 seen, cam00)
    assert obs["cam00"]["u"].size == 15 and obs["cam01"]["u"].size == 0
    assert "Cross-camera agreement" in text and "20 seen by two or more cameras" in text
    assert "cam00 + cam01" in text


def test_report_board_height_from_argument() -> None:
    result = make_result(("pinhole",))
    assert report.board_height(result, None, None) == pytest.approx(0.45)
    assert report.board_height(result, None, 0.3) == pytest.approx(0.3)
    page = report.render(result, board_height_m=0.3)
    assert "z = 0.3 m" in page


def test_cli_report(tmp_path: Path) -> None:
    rpath = tmp_path / "result.json"
    io.write_model(rpath, make_result(("eucm", "eucm"), n_presses=10))
    out = tmp_path / "r" / "report.html"
    res = run_cli(["report", rpath, "-o", out])
    assert "report: accepted, 2 cameras" in res.output
    check_self_contained(parse(out.read_text()))
    run_cli(["report", tmp_path / "missing.json", "-o", out], expect=3)


def test_footprint_of_a_downward_pinhole_matches_similar_triangles() -> None:
    from pixart_cli.report import footprint

    result = make_result(("pinhole",))
    cam = result.cameras[0]  # at (0, 0, 2.6), R = rot_y(pi): x_cam = -x_ref, y_cam = y_ref
    fx, fy, cx, cy = cam.values
    [fp] = footprint.footprints(result, 0.45, {cam.name: (1024, 768)})
    assert fp.complete
    depth = 2.6 - 0.45
    corners = np.array([[0, 0], [1023, 0], [1023, 767], [0, 767]], dtype=float)
    expect = np.column_stack([-(corners[:, 0] - cx) / fx * depth, (corners[:, 1] - cy) / fy * depth])
    got, ok = footprint.on_plane(cam, corners, 0.45)
    assert ok.all() and np.allclose(got, expect, atol=1e-9)
    raster, ext = footprint.coverage_raster([fp], step_m=0.01)
    area = raster.sum() * (ext[1] - ext[0]) / (raster.shape[1] - 1) * (ext[3] - ext[2]) / (raster.shape[0] - 1)
    true_area = (1023 / fx * depth) * (767 / fy * depth)
    assert area == pytest.approx(true_area, rel=0.03)  # 1 cm cells on a ~1.8 x 1.4 m rectangle


def test_residuals_beside_the_result_are_used(tmp_path: Path) -> None:
    full = make_result(("pinhole", "pinhole"), n_presses=12)
    side = tmp_path / "result_residuals.json"
    io.write_json(side, [r.model_dump(mode="json") for r in full.residuals or []])
    lean = full.model_copy(update={"residuals": None, "residuals_file": side.name})
    rpath = tmp_path / "result.json"
    io.write_model(rpath, lean)
    attached = report.attach_residuals(io.read_model(rpath, Result), str(rpath))
    assert attached.residuals == full.residuals and attached.residuals_file is None
    out = tmp_path / "report.html"
    run_cli(["report", rpath, "-o", out])
    assert "does not embed its residuals" not in out.read_text()
    run_cli(["export", rpath, "-f", "json", "-o", tmp_path / "exp"])
    assert (tmp_path / "exp" / side.name).read_bytes() == side.read_bytes()
    side.write_text('[{"press": "x"}]')
    res = run_cli(["report", rpath, "-o", out], expect=3)
    assert "result_residuals.json" in res.output


def test_fidelity_table_says_kb_is_exported_exactly() -> None:
    from pixart_cli.report.stage import render
    from tests.result_factory import make_result

    html = render(make_result(models=("kb", "eucm"), n_presses=10))
    table = html[html.index("Export fidelity"):]
    kb_row = table[table.index("<b>cam00</b>"):table.index("<b>cam01</b>")]
    assert "exact (fisheye / equidistant)" in kb_row
    eucm_row = table[table.index("<b>cam01</b>"):table.index("</table>")]
    assert "exact (fisheye" not in eucm_row
