"""Option validation: non-finite and out-of-range floats are one-line usage errors (exit 2), help
texts state the accepted ranges, and the report draws no empty legend."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import click
import pytest

from pixart_cli import io
from pixart_cli.cli import cli
from pixart_cli.commands.common import FiniteFloat, finite_float
from pixart_cli.report import stage as report
from tests.conftest import run_cli
from tests.result_factory import make_result

# commands whose float options this module vouches for (solve and capture belong to other areas)
SWEPT = ("filter", "merge", "localize", "report", "simulate")


def _usage_error(res: click.testing.Result, option: str) -> None:
    """Click's usage block and exactly one error line naming the option, no internal error."""
    errors = [ln for ln in res.stderr.splitlines() if ln.startswith("Error:")]
    assert len(errors) == 1 and option in errors[0], res.stderr
    assert "internal error" not in res.output and "Traceback" not in res.output


def test_finite_float_rejects_nan_inf_and_out_of_range() -> None:
    t = finite_float(-10.0, 10.0)
    assert t.convert("0.45", None, None) == 0.45 and t.convert(10.0, None, None) == 10.0
    assert t.convert("-10", None, None) == -10.0
    for bad in ("nan", "NaN", "inf", "-inf", "1e400", "10.0001", "-11", "x", float("nan")):
        with pytest.raises(click.BadParameter):
            t.convert(bad, None, None)
    positive = finite_float(min=0.0, min_open=True)
    assert positive.convert("1e-9", None, None) == 1e-9
    with pytest.raises(click.BadParameter):
        positive.convert("0", None, None)
    # unbounded: only the non-finite values are refused
    free = finite_float()
    assert free.convert("-1e300", None, None) == -1e300
    assert math.isnan(click.FloatRange(-10, 10).convert("nan", None, None))  # why this type exists


@pytest.mark.parametrize("name", SWEPT)
def test_every_float_option_rejects_non_finite_values(name: str) -> None:
    # the sweep: a plain float or a FloatRange lets nan through (and nan crashed or misbehaved)
    cmd = cli.get_command(click.Context(cli), name)
    assert cmd is not None
    floats = [p for p in cmd.params if isinstance(p.type, click.types.FloatParamType | FiniteFloat)]
    plain = [p.name for p in floats if not isinstance(p.type, FiniteFloat)]
    assert plain == [], f"pixart {name}: float options without the finite check: {plain}"


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "99", "-10.5"])
def test_report_board_height_is_checked(tmp_path: Path, value: str) -> None:
    rpath = tmp_path / "result.json"
    io.write_model(rpath, make_result(("eucm", "eucm"), n_presses=10))
    res = run_cli(["report", rpath, "--board-height", value, "-o", tmp_path / "r.html"], expect=2)
    _usage_error(res, "--board-height")
    assert not (tmp_path / "r.html").exists()


def test_report_with_footprints_missing_the_plane_warns_nothing(tmp_path: Path) -> None:
    # cameras at z ~ 2.6 m: a plane at 5 m is above them, no footprint outline is drawn, and the
    # top view used to call legend() with no labelled artist (a matplotlib UserWarning on stderr)
    result = make_result(("eucm", "eucm"), n_presses=10)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        page = report.render(result, board_height_m=5.0)
    assert "z = 5 m" in page
    rpath = tmp_path / "result.json"
    io.write_model(rpath, result)
    res = run_cli(["report", rpath, "--board-height", "5", "-o", tmp_path / "r.html"])
    assert "Warning" not in res.stderr and "legend" not in res.stderr


def test_simulate_presses_range_says_what_is_accepted(tmp_path: Path) -> None:
    res = run_cli(["simulate", "--preset", "ceiling4", "--presses", "0", "--out", tmp_path / "s"],
                  expect=2)
    _usage_error(res, "--presses")
    help_text = run_cli(["simulate", "--help"]).output
    assert "x>=0" in help_text and "--robots" in help_text  # 0 presses: a driving run (issue 16)


@pytest.mark.parametrize("option", ["--duration-s", "--rate-hz", "--noise-px", "--glitch-rate",
                                    "--lost-rate", "--silent-s", "--moving-fraction",
                                    "--tilted-fraction", "--max-tilt-deg", "--cutoff-deg",
                                    "--start-time"])
def test_simulate_float_options_reject_nan(tmp_path: Path, option: str) -> None:
    res = run_cli(["simulate", "--preset", "ceiling4", "--presses", "1", option, "nan",
                   "--out", tmp_path / "s"], expect=2)
    _usage_error(res, option)
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize(("option", "value"), [("--gate-px", "nan"), ("--outlier-sigma", "inf"),
                                               ("--drift-f", "nan"), ("--drift-min-px", "nan"),
                                               ("--stuck-px", "-inf")])
def test_filter_float_options_reject_non_finite(tmp_path: Path, sample_rig_path: Path,
                                                option: str, value: str) -> None:
    res = run_cli(["filter", tmp_path / "raw.json", "--rig", sample_rig_path, option, value,
                   "-o", tmp_path / "b.json"], expect=2)
    _usage_error(res, option)
