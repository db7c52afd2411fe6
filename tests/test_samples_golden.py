"""Golden files: the pipeline on the bundled sample capture reproduces samples/out/ on any machine.

`make samples` regenerates samples/out/; these tests fail when a code change alters a stage's output
without the samples being regenerated (or when a stage stops being deterministic), but not when another
CPU, BLAS kernel, thread count or numpy build reorders a sum. Every tolerance is stated in a unit that
means something (tests/tolerance.py):

* blinks, sets, job data: structure, counts, ids and flags exactly; floats (means, spreads through sqrt,
  standard errors) to 1e-12 relative -- a few ulps of a reduction, nothing a real change could hide in.
* the solve: every intrinsic and every pose component within 1e-3 of its own reported sigma; rms_px,
  costs and gate values to 1e-7 relative; the verdict, the gates passed and every count exactly. The
  solver stops on a relative cost decrease of 1e-10, so a weakly determined parameter (alpha at this
  field of view) is defined only to ~1e-8 relative: 1e-3 sigma is ~1e4 times that band and ~1e3 times
  below anything a user could see.

The same checks hold after every start value of the job is perturbed by 1e-12 relative (a one-ulp-scale
change of the input, what another machine's parser or rounding could do), and were run under
OPENBLAS_NUM_THREADS=1/2 and OPENBLAS_CORETYPE=Prescott/Haswell (docs/job_solve.md).
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pytest

from tests.conftest import SAMPLES, run_cli
from tests.tolerance import confirm_equal, confirm_tree_equal, rotation_angle_between

GOLDEN = SAMPLES / "out"

pytestmark = pytest.mark.skipif(not (GOLDEN / "sets.json").exists(), reason="samples/out not generated")

#: floats of the deterministic stages (averages, sqrt of variances) may differ in their last ulps.
REDUCTION_REL = 1e-12
#: solve results: a fraction of their own reported sigma.
SIGMA_FRACTION = 1e-3
#: rms_px, costs, gate values: relative.
COST_REL = 1e-7
#: a residual component in px: 1e-3 of the 0.15 px pixel noise of the samples.
RESIDUAL_PX = 1.5e-4


def _load(path: Path) -> Any:
    return orjson.loads(path.read_bytes())


def _strip(obj: Any, keys: set[str]) -> Any:
    """Drop provenance-like keys (paths, hashes, times) recursively."""
    if isinstance(obj, dict):
        return {k: _strip(v, keys) for k, v in obj.items() if k not in keys}
    if isinstance(obj, list):
        return [_strip(v, keys) for v in obj]
    return obj


@pytest.fixture(scope="module")
def rerun(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Capture, filter and merge the sample log again, from inside a copy of samples/."""
    work = tmp_path_factory.mktemp("golden")
    for name in ("rig.json", "capture.log.gz"):
        shutil.copy(SAMPLES / name, work / name)
    out = work / "out"
    rig = str(work / "rig.json")
    run_cli(["capture", "--rig", rig, "--from-log", str(work / "capture.log.gz"), "-o", str(out / "raw.json")])
    run_cli(["filter", str(out / "raw.json"), "--rig", rig, "-o", str(out / "blinks.json")])
    run_cli(["merge", str(out / "blinks.json"), "--rig", rig, "-o", str(out / "sets.json")])
    run_cli(["job", "--rig", rig, str(out / "sets.json"), "-o", str(out / "job.json")])
    return out


PROVENANCE = {"source", "sources", "sha256", "path"}


def test_blinks_match_golden(rerun: Path) -> None:
    got = _strip(_load(rerun / "blinks.json"), PROVENANCE)
    want = _strip(_load(GOLDEN / "blinks.json"), PROVENANCE)
    confirm_tree_equal(got["blinks"], want["blinks"], eps=REDUCTION_REL, what="blinks")
    confirm_tree_equal(got, want, eps=REDUCTION_REL)


def test_sets_match_golden(rerun: Path) -> None:
    got = _strip(_load(rerun / "sets.json"), PROVENANCE)
    want = _strip(_load(GOLDEN / "sets.json"), PROVENANCE)
    confirm_tree_equal(got["observations"], want["observations"], eps=REDUCTION_REL, what="observations")
    confirm_tree_equal(got, want, eps=REDUCTION_REL)


def test_job_data_match_golden(rerun: Path) -> None:
    confirm_tree_equal(_load(rerun / "job_data.json"), _load(GOLDEN / "job_data.json"), eps=REDUCTION_REL)


def check_result_matches(got: dict[str, Any], want: dict[str, Any]) -> dict[str, float]:
    """Assert a solve result equals the golden one within the tolerances above; return the worst
    error found per kind (in its unit) for the caller to print."""
    worst: dict[str, float] = {}

    def note(kind: str, err: float) -> None:
        worst[kind] = max(worst.get(kind, 0.0), err)

    assert got["verdict"]["status"] == want["verdict"]["status"]
    assert got["verdict"]["failed"] == want["verdict"]["failed"]
    assert len(got["verdict"]["gates"]) == len(want["verdict"]["gates"])
    for gg, gw in zip(got["verdict"]["gates"], want["verdict"]["gates"], strict=True):
        assert (gg["name"], gg["camera"], gg["passed"], gg["threshold"]) == \
            (gw["name"], gw["camera"], gw["passed"], gw["threshold"])
        note("cost_rel", confirm_equal(gg["value"], gw["value"], eps=COST_REL, relative=True,
                                       what=f"gate {gg['name']} {gg['camera']}"))
    assert got["n_points"] == want["n_points"]
    assert got["convergence"]["success"] == want["convergence"]["success"]
    assert got["convergence"]["status"] == want["convergence"]["status"]
    note("cost_rel", confirm_equal(got["rms_px"], want["rms_px"], eps=COST_REL, relative=True, what="rms_px"))
    # The final cost only: the initial cost is whatever the board-pose initialisation (its own small
    # iterative fits, stopped on a tolerance) starts from, not a property of the result.
    note("cost_rel", confirm_equal(got["convergence"]["final_cost"], want["convergence"]["final_cost"],
                                   eps=COST_REL, relative=True, what="final_cost"))
    assert [w["code"] for w in got["warnings"]] == [w["code"] for w in want["warnings"]]

    position_sigmas = []
    for cg, cw in zip(got["cameras"], want["cameras"], strict=True):
        name = cw["name"]
        for key in ("name", "model", "params", "fixed", "n_observations", "n_points", "n_outliers"):
            assert cg[key] == cw[key], f"{name}.{key}: {cg[key]!r} vs {cw[key]!r}"
        note("sigma", confirm_equal(cg["values"], cw["values"], eps=SIGMA_FRACTION, sigma=cw["sigma"],
                                    what=f"{name} intrinsics"))
        tg, tw = np.asarray(cg["T_ref_cam"]), np.asarray(cw["T_ref_cam"])
        note("sigma", confirm_equal(tg[:3, 3], tw[:3, 3], eps=SIGMA_FRACTION, sigma=cw["position_sigma_m"],
                                    what=f"{name} position"))
        rot = rotation_angle_between(tg[:3, :3], tw[:3, :3])
        note("sigma", confirm_equal(rot, np.zeros(3), eps=SIGMA_FRACTION,
                                    sigma=min(cw["rotation_sigma_rad"]), what=f"{name} rotation"))
        note("cost_rel", confirm_equal(cg["rms_px"], cw["rms_px"], eps=COST_REL, relative=True,
                                       what=f"{name} rms_px"))
        # A sigma's own sampling uncertainty is ~1/sqrt(2 n) (~5 % here): 1e-4 relative is far inside.
        sg = [np.nan if s is None else s for s in cg["sigma"]]
        sw = [np.nan if s is None else s for s in cw["sigma"]]
        note("sigma_rel", confirm_equal(sg, sw, eps=1e-4, relative=True, what=f"{name} sigma"))
        position_sigmas.extend(cw["relative_position_sigma_m"])

    # Board poses carry no sigma of their own; they are fixed relative to the cameras that see them,
    # so they get the same fraction of the smallest relative camera position sigma (a few mm here).
    assert [(b["press"], b["session"]) for b in got["board_poses"]] == \
        [(b["press"], b["session"]) for b in want["board_poses"]]
    board_m = SIGMA_FRACTION * min(position_sigmas)
    for bg, bw in zip(got["board_poses"], want["board_poses"], strict=True):
        tg, tw = np.asarray(bg["T_ref_board"]), np.asarray(bw["T_ref_board"])
        note("board_m", confirm_equal(tg[:3, 3], tw[:3, 3], eps=board_m, what=f"board {bw['press']} (m)"))
        note("board_rad", confirm_equal(rotation_angle_between(tg[:3, :3], tw[:3, :3]), np.zeros(3),
                                        eps=board_m, what=f"board {bw['press']} rotation (rad)"))

    assert len(got["residuals"]) == len(want["residuals"])
    assert [(r["press"], r["camera"], r["point"], r["outlier"]) for r in got["residuals"]] == \
        [(r["press"], r["camera"], r["point"], r["outlier"]) for r in want["residuals"]]
    du = [[r["du"], r["dv"]] for r in got["residuals"]]
    dw = [[r["du"], r["dv"]] for r in want["residuals"]]
    note("residual_px", confirm_equal(du, dw, eps=RESIDUAL_PX, what="residuals (px)"))
    return worst


def _solve(job: Path, out: Path) -> dict[str, Any]:
    run_cli(["solve", str(job), "-o", str(out), "--max-rms", "1.0"])
    result: dict[str, Any] = _load(out)
    return result


def test_result_matches_golden(rerun: Path) -> None:
    """The solve of the re-made job equals the golden result within a fraction of its own sigma."""
    worst = check_result_matches(_solve(rerun / "job.json", rerun / "result.json"), _load(GOLDEN / "result.json"))
    print("golden solve, worst errors:", worst)


def _perturb(values: list[Any], k: int, rel: float) -> tuple[list[Any], int]:
    out = []
    for v in values:
        if isinstance(v, list):
            sub, k = _perturb(v, k, rel)
            out.append(sub)
        elif isinstance(v, float | int) and not isinstance(v, bool):
            out.append(float(v) * (1.0 + rel * (1 if k % 2 else -1)) if v != 0 else (rel if k % 2 else -rel))
            k += 1
        else:
            out.append(v)
    return out, k


def test_result_stable_under_perturbed_start(tmp_path: Path) -> None:
    """Every start value of the sample job (camera intrinsics, pose guesses) moved by 1e-12 relative,
    alternating in sign (zeros moved by 1e-12 absolute): the solve still matches the golden result."""
    job = _load(GOLDEN / "job.json")
    n = 0
    for item in job["transformations"] + job["cameras"]:
        if isinstance(item.get("value"), list):
            item["value"], n = _perturb(item["value"], n, 1e-12)
    assert n >= 4 * 6 + 4 * 6, f"only {n} start values perturbed"
    (tmp_path / "job.json").write_bytes(orjson.dumps(job))
    for f in GOLDEN.glob("job_data*.json"):   # absent LEDs have files of their own (docs/visgeom.md)
        shutil.copy(f, tmp_path / f.name)
    worst = check_result_matches(_solve(tmp_path / "job.json", tmp_path / "result.json"),
                                 _load(GOLDEN / "result.json"))
    print(f"{n} start values perturbed by 1e-12 relative, worst errors:", worst)
