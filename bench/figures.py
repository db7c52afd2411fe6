"""Every figure README.md and docs/ quote, with the command that produces it: ``python -m bench figures``
(``make figures``).

Each :class:`Figure` names the document and the pattern that finds the quoted number there, and the
command that measures it: a pytest node run with ``-s`` (the test prints ``FIGURE <key>: ...`` lines,
so the figure is the tested value) or a benchmark. The command prints, per figure, the number quoted,
the number measured now, the command, and ``ok`` / ``DIFFERS``; exit 1 if any differs.

    python -m bench figures            # measure every figure (several minutes on 2 cores)
    python -m bench figures --list     # only the quoted figures and their commands, nothing run
    python -m bench figures KEY ...    # just those

Timings and drop rates depend on the machine and its load: those figures are printed, and a
difference is reported, but the docs say under which load they were taken. A test
(tests/test_figures.py) checks that every registered figure is still quoted where it says, so a doc
edit cannot silently drop the link to its command.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Figure:
    key: str
    doc: str                   # file (relative to the repository) that quotes the figure
    quote: str                 # regex with one group: the quoted number in ``doc``
    command: tuple[str, ...]   # argv, run in the repository root
    measured: str              # regex with one group: the number in the command's output
    env: dict[str, str] = field(default_factory=dict)
    load_dependent: bool = False

    def shell(self) -> str:
        env = " ".join(f"{k}={v}" for k, v in self.env.items())
        return (env + " " if env else "") + " ".join(self.command)


def _pytest(node: str) -> tuple[str, ...]:
    return ("python", "-m", "pytest", "-q", "-s", "-p", "no:cacheprovider", node)


_STEREO = "tests/test_solve_stereo.py::test_cli_outlier_sigma_on_stereo"
_KNOCKED = "tests/test_nightly_e2e.py::test_knocked_camera_is_reported_by_name_and_only_it"
_CAPTURE = ("python", "-m", "bench", "capture")

FIGURES: list[Figure] = [
    Figure("stereo_rms", "README.md", r"as a `radtan` job with `--outlier-sigma 0`: RMS ([0-9.]+) px",
           _pytest(f"{_STEREO}[0]"), r"FIGURE stereo_rms: RMS ([0-9.]+) px"),
    Figure("stereo_rms_cv2", "README.md", r"the same as `cv2\.stereoCalibrate\(flags=0\)` \(([0-9.]+) px\)",
           _pytest(f"{_STEREO}[0]"), r"FIGURE stereo_rms: .*cv2\.stereoCalibrate\(flags=0\) ([0-9.]+) px"),
    Figure("stereo_rejected", "docs/job_solve.md", r"default `--outlier-sigma 5` rejects (\d+) of 2,700",
           _pytest(f"{_STEREO}[5]"), r"FIGURE stereo_rejected: (\d+) of 2,700"),
    Figure("nightly_knocked", "README.md", r"knocked by 2 cm is reported by name \(([0-9.]+) sigma\)",
           _pytest(_KNOCKED), r"FIGURE nightly_knocked: ([0-9.]+) sigma"),
    Figure("nightly_knocked_doc", "docs/nightly_localize.md", r"reports cam02 at [0-9.]+ mm, ([0-9.]+) sigma",
           _pytest(_KNOCKED), r"FIGURE nightly_knocked: ([0-9.]+) sigma"),
    Figure("slcan_python_can_drop", "README.md", r"python-can's own slcan interface on the same adaptor: .*?; (\d+) % at load",
           _CAPTURE, r"python-can\s+dropped by the adaptor\s+[0-9,]+ \(\s*([0-9]+)(?:\.[0-9])? %\)",
           env={"BENCH_PARTS": "live"}, load_dependent=True),
    Figure("slcan_chunked_drop", "README.md", r"through a pty adaptor: (\d+) frames dropped",
           _CAPTURE, r"chunked\s+dropped by the adaptor\s+([0-9,]+) ",
           env={"BENCH_PARTS": "live"}, load_dependent=True),
    Figure("capture_peak_memory_0.5M", "README.md", r"peak memory bounded: ([0-9.]+) MB at 0\.5 M frames",
           _CAPTURE, r"500,000 frames .*?([0-9.]+) MB peak", env={"BENCH_PARTS": "memory"},
           load_dependent=True),
    Figure("capture_peak_memory_2M", "README.md", r"MB at 0\.5 M frames, ([0-9.]+) MB at 2 M",
           _CAPTURE, r"2,000,000 frames .*?([0-9.]+) MB peak", env={"BENCH_PARTS": "memory"},
           load_dependent=True),
    Figure("track_live_p99", "README.md", r"latency p99 ([0-9.]+) ms on an idle machine",
           ("python", "-m", "bench", "track"), r"live track: .*?latency p50 [0-9.]+ ms, p99 ([0-9.]+) ms",
           env={"BENCH_PARTS": "live", "BENCH_TRACK_LIVE_S": "15"}, load_dependent=True),
    Figure("track_labcal_one_camera", "README.md", r"after aligning x, y, yaw: p95 [0-9.]+-([0-9.]+) mm one camera",
           _pytest("tests/test_track_sim.py::test_with_the_pipelines_own_calibration"),
           r"FIGURE track_labcal: ceiling16 p95 ([0-9.]+) mm one camera"),
]


def _quoted(fig: Figure) -> str | None:
    text = (ROOT / fig.doc).read_text()
    m = re.search(fig.quote, text)
    return m.group(1) if m else None


def _same(a: str, b: str) -> bool:
    try:
        return float(a.replace(",", "")) == float(b.replace(",", ""))
    except ValueError:
        return a == b


def main(argv: list[str]) -> int:
    listing = "--list" in argv
    keys = [a for a in argv if not a.startswith("-")]
    figs = [f for f in FIGURES if not keys or f.key in keys]
    outputs: dict[tuple[tuple[str, ...], tuple[tuple[str, str], ...]], str] = {}
    bad = 0
    for fig in figs:
        quoted = _quoted(fig)
        line = f"{fig.key}: {fig.doc} quotes {quoted!s}  <- {fig.shell()}"
        if listing:
            print(line, flush=True)
            continue
        cache = (fig.command, tuple(sorted(fig.env.items())))
        if cache not in outputs:
            argv_ = [sys.executable if fig.command[0] == "python" else fig.command[0], *fig.command[1:]]
            proc = subprocess.run(argv_, cwd=ROOT, env={**os.environ, **fig.env}, capture_output=True,
                                  text=True)
            outputs[cache] = proc.stdout + proc.stderr
        m = re.search(fig.measured, outputs[cache])
        got = m.group(1) if m else None
        ok = quoted is not None and got is not None and _same(quoted, got)
        bad += not ok
        note = " (machine- and load-dependent)" if fig.load_dependent else ""
        print(f"{line}\n    measured {got!s}: {'ok' if ok else 'DIFFERS'}{note}", flush=True)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
