"""Every figure registered in bench/figures.py (``make figures``) is still quoted where it says, and
every FIGURE line it reads is printed by the test it names, so README.md / docs and the commands that
measure their numbers cannot drift apart silently (issue 11 item 3). Measuring is ``make figures``."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from bench.figures import FIGURES, ROOT, _quoted


@pytest.mark.parametrize("fig", FIGURES, ids=[f.key for f in FIGURES])
def test_figure_is_quoted_where_registered(fig) -> None:  # type: ignore[no-untyped-def]
    assert _quoted(fig) is not None, f"{fig.doc}: no text matches {fig.quote!r} ({fig.key})"


@pytest.mark.parametrize("fig", [f for f in FIGURES if "pytest" in f.command],
                         ids=[f.key for f in FIGURES if "pytest" in f.command])
def test_named_test_prints_the_figure(fig) -> None:  # type: ignore[no-untyped-def]
    path, _, name = fig.command[-1].partition("::")
    source = Path(ROOT / path).read_text()
    assert f"def {name.split('[')[0]}(" in source, fig.command[-1]
    key = re.match(r"FIGURE (\w+):", fig.measured)
    assert key and f"FIGURE {key.group(1)}:" in source, f"{path} prints no 'FIGURE {key}' line"


def test_the_stale_figures_of_issue_11_are_gone() -> None:
    readme = (ROOT / "README.md").read_text()
    for stale in ("28 % dropped", "125-134 MB", "(14 sigma)", "RMS 0.1739 px"):
        assert stale not in readme, stale
