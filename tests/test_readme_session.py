"""The README's "A session" block (and any other shell block of README.md or docs/*.md marked with
an HTML comment starting ``<!-- session``) runs as written, in an empty temporary folder, with the
installed ``pixart`` first on PATH (issue 11 item 2). A line ending in ``# live`` needs hardware (an
slcan adaptor on /dev/ttyACM0) and is left out; every other line must succeed (``bash -e``), so a
command, file name or option that drifts from the code fails here. A block followed by one marked
``<!-- output -->`` must print each of its lines exactly (the simulator is deterministic)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MARKER = re.compile(r"<!-- session.*?-->\s*\n```(?:sh|bash)\n(.*?)\n```"
                    r"(?:\s*\n<!-- output.*?-->\s*\n```\n(.*?)\n```)?", re.S)


def session_blocks() -> list[tuple[str, int, str]]:
    """(file, line, script) of every marked block; a block followed by an ``<!-- output -->`` block
    gets that output appended to the script as ``#> `` lines (checked against what it prints)."""
    out = []
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        text = path.read_text()
        for m in MARKER.finditer(text):
            line = text.count("\n", 0, m.start(1)) + 1
            claimed = "".join(f"\n#> {ln}" for ln in (m.group(2) or "").splitlines())
            out.append((str(path.relative_to(ROOT)), line, m.group(1) + claimed))
    return out


def runnable(script: str) -> str:
    return "\n".join(ln for ln in script.splitlines() if not ln.rstrip().endswith("# live"))


def test_readme_has_a_marked_session() -> None:
    blocks = session_blocks()
    assert any(f == "README.md" for f, _, _ in blocks), "README.md: no <!-- session --> block"
    readme = next(s for f, _, s in blocks if f == "README.md")
    # the block shows live capture (skipped here) and a replay (run here)
    assert "--interface slcan" in readme and "--from-log" in readme
    assert sum(ln.rstrip().endswith("# live") for ln in readme.splitlines()) == 1


@pytest.mark.parametrize(("doc", "line", "script"), session_blocks(),
                         ids=[f"{f}:{n}" for f, n, _ in session_blocks()])
def test_session_block_runs_as_written(tmp_path: Path, doc: str, line: int, script: str) -> None:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    proc = subprocess.run(["bash", "-e", "-o", "pipefail", "-c", runnable(script)], cwd=tmp_path,
                          env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, (
        f"{doc}:{line}: the session block failed (exit {proc.returncode})\n"
        f"stderr (last 2000 chars): {proc.stderr[-2000:]}")
    printed = set(proc.stderr.splitlines()) | set(proc.stdout.splitlines())
    for claimed in (ln[3:] for ln in script.splitlines() if ln.startswith("#> ")):
        assert claimed in printed, f"{doc}:{line}: claims the output line\n{claimed}\nbut printed\n{proc.stderr}"
    if doc == "README.md":
        # what the block promises exists afterwards
        for name in ("sim/truth.json", "sim/rig.json", "raw.json", "blinks.json", "sets.json", "job.json",
                     "result.json", "points.json", "report.html", "calibrations/current/result.json"):
            assert (tmp_path / name).exists(), f"{doc}: {name} missing after the session"
        assert any((tmp_path / "calib").iterdir())
        # every stage printed its one summary line, starting with the stage's name
        for stage in ("simulate", "capture", "filter", "merge", "job", "solve", "localize", "export",
                      "report"):
            assert re.search(rf"^{stage}: ", proc.stderr, re.M), f"no '{stage}:' summary line"
