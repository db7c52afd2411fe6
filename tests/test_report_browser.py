"""The report in a real headless browser: Debian's chromium driven by chromedriver over the W3C
WebDriver protocol (plain HTTP on 127.0.0.1, no extra dependency). The page must load with no
severe console message and every image must decode and render at its declared size.

Also usable as a tool: ``python -m tests.test_report_browser REPORT.html SHOT.png`` saves a
screenshot of the report (docs/report.png).
"""

from __future__ import annotations

import base64
import json
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")


class WebDriver:
    """A chromedriver process we start, and one browser session on it."""

    def __init__(self, profile_dir: Path, width: int = 1320, height: int = 1800) -> None:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.proc = subprocess.Popen([str(CHROMEDRIVER), f"--port={self.port}"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.base = f"http://127.0.0.1:{self.port}"
        self.session: str | None = None
        try:
            self._wait_ready()
            caps = {"capabilities": {"alwaysMatch": {
                "browserName": "chrome",
                "goog:chromeOptions": {"binary": str(CHROMIUM), "args": [
                    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                    "--no-first-run", "--disable-dev-shm-usage", f"--user-data-dir={profile_dir}",
                    f"--window-size={width},{height}", "--hide-scrollbars"]},
                "goog:loggingPrefs": {"browser": "ALL"}}}}
            self.session = self._call("POST", "/session", caps)["sessionId"]
        except BaseException:
            self.close()
            raise

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                if self._call("GET", "/status").get("ready"):
                    return
            except (urllib.error.URLError, ConnectionError):
                pass
            time.sleep(0.1)
        raise RuntimeError("chromedriver did not become ready in 30 s")

    def _call(self, method: str, path: str, body: Any = None) -> Any:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, method=method,
                                     headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=120) as resp:
                return json.loads(resp.read())["value"]
        except urllib.error.HTTPError as exc:
            raise RuntimeError(f"webdriver {method} {path}: {exc.read()[:500]!r}") from None

    def cmd(self, method: str, path: str, body: Any = None) -> Any:
        return self._call(method, f"/session/{self.session}{path}", body)

    def open(self, url: str) -> None:
        self.cmd("POST", "/url", {"url": url})

    def run(self, script: str) -> Any:
        return self.cmd("POST", "/execute/sync", {"script": script, "args": []})

    def console(self) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = self.cmd("POST", "/se/log", {"type": "browser"})
        return out

    def screenshot(self) -> bytes:
        return base64.b64decode(self.cmd("GET", "/screenshot"))

    def close(self) -> None:
        if self.session:
            try:
                self._call("DELETE", f"/session/{self.session}")
            except (RuntimeError, urllib.error.URLError, ConnectionError):
                pass
            self.session = None
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


IMAGES_JS = """
return Array.from(document.images).map(function (im) {
  var r = im.getBoundingClientRect();
  return {complete: im.complete, nw: im.naturalWidth, nh: im.naturalHeight,
          w: r.width, h: r.height, aw: im.getAttribute('width'), ah: im.getAttribute('height')};
});
"""


def screenshot(html_path: Path, png_path: Path, width: int = 1320, height: int = 1800) -> None:
    """Save a screenshot (top ``width`` x ``height`` px) of a report opened in chromium."""
    with tempfile.TemporaryDirectory() as profile:
        drv = WebDriver(Path(profile), width, height)
        try:
            drv.open(html_path.resolve().as_uri())
            png_path.write_bytes(drv.screenshot())
        finally:
            drv.close()


needs_browser = pytest.mark.skipif(not (CHROMIUM.exists() and CHROMEDRIVER.exists()),
                                   reason="chromium / chromedriver not installed "
                                          "(apt packages chromium, chromium-driver; .ci/run installs them)")


@needs_browser
@pytest.mark.slow
def test_report_renders_in_headless_chromium(tmp_path: Path) -> None:
    from pixart_cli import io
    from pixart_cli.report import stage as report
    from tests.result_factory import make_result

    result = make_result(("eucm", "radtan", "pinhole", "eucm"), n_presses=30)
    page = tmp_path / "report.html"
    io.write_text_atomic(page, report.render(result))
    drv = WebDriver(tmp_path / "profile")
    try:
        drv.open(page.as_uri())
        assert drv.run("return document.readyState") == "complete"
        assert drv.run("return document.title") == "pixart calibration report"
        body = drv.run("return document.body.innerText")
        assert "ACCEPTED" in body and all(c.name in body for c in result.cameras)
        images = drv.run(IMAGES_JS)
        assert len(images) == len(result.cameras) + 2
        for im in images:
            assert im["complete"] and im["nw"] > 0 and im["nh"] > 0, im
            # rendered at its natural size, which is the size the page declares
            assert (im["w"], im["h"]) == (im["nw"], im["nh"]) == (int(im["aw"]), int(im["ah"])), im
        severe = [e for e in drv.console() if e.get("level") == "SEVERE"]
        assert not severe, severe
        shot = drv.screenshot()
        assert shot[:8] == b"\x89PNG\r\n\x1a\n" and len(shot) > 10_000
    finally:
        drv.close()


if __name__ == "__main__":  # pragma: no cover - the docs screenshot tool
    screenshot(Path(sys.argv[1]), Path(sys.argv[2]), 1320, 2900)
