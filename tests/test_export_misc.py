"""Export registry, the json and visgeom formats, the model fit and the ``pixart export`` command."""

from __future__ import annotations

import importlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from pixart_cli import cameras, io
from pixart_cli import export as exporters
from pixart_cli.cameras import fit as fitmod
from pixart_cli.errors import UsageError
from pixart_cli.export import stage as export
from pixart_cli.models.result import Result
from tests.conftest import SAMPLES, run_cli
from tests.result_factory import make_result, project


def test_registry_lists_every_format_with_its_exporter() -> None:
    assert list(export.FORMATS) == ["opencv", "ros", "pixart-ros", "visgeom", "json"]
    for name, info in export.FORMATS.items():
        exp = exporters.get(name)
        assert exp.name == name and importlib.import_module(info.module).EXPORTER is exp
    with pytest.raises(KeyError, match="choose one of opencv"):
        exporters.get("nope")


def test_unknown_format_is_a_usage_error(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="unknown export format 'nope'"):
        export.run(make_result(("pinhole",)), "nope", tmp_path)


def test_json_round_trip(tmp_path: Path) -> None:
    result = make_result(("eucm", "radtan"))
    [path] = export.run(result, "json", tmp_path)
    assert path.name == "result.json"
    assert io.read_model(path, Result) == result


def test_visgeom_export_re_solves_to_the_same_result(tmp_path: Path) -> None:
    """Solve the samples' job, export visgeom, re-solve the exported folder as it is: the same
    problem from its own solution. Tolerances: intrinsics and camera positions within 1 % of their
    sigma (measured ~1e-5 sigma; before the fix the focal lengths moved by 0.35 sigma since every
    prior was re-centred on the solution and the partial-view presses restarted at identity),
    every board pose within 1e-4 (m, rotation-matrix entries), the same presses, the same final
    cost to 1e-6 relative. Iterations: the final LM after the probe takes 8 on the samples
    (the probe slides along alpha-beta before beta is fixed); the first solve takes ~50, before
    the fix the re-solve took 15: at most 12."""
    src = tmp_path / "src"
    src.mkdir()
    for f in [SAMPLES / "out" / "job.json", *(SAMPLES / "out").glob("job_data*.json")]:
        shutil.copy(f, src / f.name)
    run_cli(["solve", src / "job.json", "-o", tmp_path / "first.json"])
    run_cli(["export", tmp_path / "first.json", "--format", "visgeom", "-o", tmp_path / "vg"])
    job = json.loads((tmp_path / "vg" / "job.json").read_text())
    first = json.loads((tmp_path / "first.json").read_text())
    seq = next(t for t in job["transformations"] if not t["global"])
    solved = {p["press"] for p in first["board_poses"]}
    # every press the solve used has its value; the others a start value listed in ``unused``
    # ("not solved, initialise"; no null, which the real visgeom cannot read)
    assert seq["prior"] is True and None not in seq["value"]
    assert set(range(len(seq["value"]))) - set(seq.get("unused", [])) == solved
    # the priors keep the original means (the rig's guesses), not the solved values
    orig = json.loads((src / "job.json").read_text())
    for t, o in zip(job["transformations"], orig["transformations"], strict=True):
        if o.get("prior_sigma_m") is not None:
            assert t["prior_value"] == o["value"] and t["value"] != o["value"]
    run_cli(["solve", tmp_path / "vg" / "job.json", "-o", tmp_path / "again.json"])
    again = json.loads((tmp_path / "again.json").read_text())
    assert again["convergence"]["iterations"] <= 12
    assert again["convergence"]["final_cost"] == pytest.approx(first["convergence"]["final_cost"], rel=1e-6)
    for a, b in zip(first["cameras"], again["cameras"], strict=True):
        for va, vb, s in zip(a["values"], b["values"], a["sigma"], strict=True):
            assert abs(vb - va) <= (0.01 * s if s is not None else 1e-9), (a["name"], va, vb, s)
        da = np.asarray(b["T_ref_cam"])[:3, 3] - np.asarray(a["T_ref_cam"])[:3, 3]
        assert np.all(np.abs(da) <= 0.01 * np.asarray(a["position_sigma_m"])), a["name"]
    pa = {p["press"]: np.asarray(p["T_ref_board"]) for p in first["board_poses"]}
    pb = {p["press"]: np.asarray(p["T_ref_board"]) for p in again["board_poses"]}
    assert pa.keys() == pb.keys()
    assert max(float(np.abs(pa[k] - pb[k]).max()) for k in pa) < 1e-4


def test_fit_recovers_a_representable_model_exactly() -> None:
    # EUCM with alpha = 0 is a pinhole: the radtan fit must find it with zero distortion
    values = [0.0, 1.0, 1203.0, 1207.0, 511.0, 380.0]
    rep = fitmod.fit("c", "eucm", values, "radtan", 1024, 768)
    assert rep.max_px < 1e-6
    assert np.allclose(rep.target_values[:4], values[2:], atol=1e-6)
    assert np.allclose(rep.target_values[4:], 0.0, atol=1e-9)


def test_fit_error_bounds_random_pixels() -> None:
    values = [0.62, 1.1, 1190.0, 1195.0, 520.0, 380.0]
    rep = fitmod.fit("c", "eucm", values, "radtan", 1024, 768)
    rng = np.random.default_rng(7)
    uv = np.column_stack([rng.uniform(0, 1023, 5000), rng.uniform(0, 767, 5000)])
    rays, ok = cameras.get("eucm").unproject(values, uv)
    assert ok.all()
    back, _ = project("radtan", rep.target_values, rays)  # OpenCV's radtan, not ours
    err = np.linalg.norm(back - uv, axis=1)
    assert err.max() <= rep.max_px * 1.05  # the 8 px check grid includes the border: 5 % margin
    assert np.sqrt(np.mean(err ** 2)) == pytest.approx(rep.rms_px, rel=0.2)


def test_exact_conversions_need_no_fit() -> None:
    assert fitmod.exact_values("pinhole", [1, 2, 3, 4], "radtan") == [1, 2, 3, 4, 0, 0, 0, 0, 0]
    assert fitmod.exact_values("radtan", [1, 2, 3, 4, 0, 0, 0, 0, 0], "pinhole") == [1, 2, 3, 4]
    assert fitmod.exact_values("radtan", [1, 2, 3, 4, 0.1, 0, 0, 0, 0], "pinhole") is None
    assert fitmod.exact_values("eucm", [0.5, 1, 2, 3, 4, 5], "radtan") is None


def test_cli_export_formats_and_summary(tmp_path: Path) -> None:
    rpath = tmp_path / "result.json"
    io.write_model(rpath, make_result(("eucm", "pinhole")))
    out = tmp_path / "out"
    res = run_cli(["export", rpath, "-f", "opencv", "-f", "pixart-ros", "-o", out])
    assert (out / "opencv" / "cam00.yaml").exists() and (out / "pixart-ros" / "01.yaml").exists()
    worst = json.loads((out / "pixart-ros" / "00.fit.json").read_text())["max_px"]
    assert f"worst {worst:.3g} px" in res.output
    run_cli(["export", rpath, "-f", "all", "-o", tmp_path / "all"])
    assert {p.name for p in (tmp_path / "all").iterdir()} == set(export.FORMATS)
    run_cli(["export", rpath, "-f", "json", "-o", tmp_path / "one"])
    assert (tmp_path / "one" / "result.json").exists()


def test_cli_export_refuses_rejected_and_bad_input(tmp_path: Path) -> None:
    rpath = tmp_path / "result.json"
    io.write_model(rpath, make_result(("pinhole",), status="rejected"))
    res = run_cli(["export", rpath, "-f", "opencv", "-o", tmp_path / "o", "--require-accepted"],
                  expect=4)
    assert "rejected" in res.output and not (tmp_path / "o").exists()
    res = run_cli(["export", rpath, "-f", "opencv", "-o", tmp_path / "o"])
    assert "REJECTED result" in res.output
    assert "verdict: rejected (rms above 1.0 px)" in (tmp_path / "o" / "cam00.yaml").read_text()
    bad = tmp_path / "bad.json"
    bad.write_text('{"schema_version": "pixart.result/1"}')
    res = run_cli(["export", bad, "-f", "json", "-o", tmp_path / "b"], expect=3)
    assert "bad.json" in res.output
    run_cli(["export", rpath, "-f", "nope", "-o", tmp_path / "b"], expect=2)


def test_run_copies_the_residuals_sidecar_beside_the_json(tmp_path: Path) -> None:
    """export.stage.run (what nightly calls) copies the sidecar, byte for byte, when told where the
    result came from; without a source path, from stdin, or in another format, nothing is copied."""
    result = make_result(("pinhole",), with_residuals=False)
    result.residuals_file = "result.residuals.json"
    src = tmp_path / "src"
    src.mkdir()
    io.write_model(src / "result.json", result)
    side = b'{"rows": [[0, 1, 0.25]]}\n'
    (src / "result.residuals.json").write_bytes(side)
    paths = export.run(result, "json", tmp_path / "a", result_path=src / "result.json")
    assert [p.name for p in paths] == ["result.json", "result.residuals.json"]
    assert (tmp_path / "a" / "result.residuals.json").read_bytes() == side
    for name, kwargs in (("b", {}), ("c", {"result_path": "-"})):
        assert [p.name for p in export.run(result, "json", tmp_path / name, **kwargs)] == ["result.json"]
        assert not (tmp_path / name / "result.residuals.json").exists()
    opencv = export.run(result, "opencv", tmp_path / "d", result_path=src / "result.json")
    assert not any(p.name == "result.residuals.json" for p in opencv)
    (src / "result.residuals.json").unlink()  # a missing sidecar is not an error
    assert len(export.run(result, "json", tmp_path / "e", result_path=src / "result.json")) == 1
    (src / "result.residuals.json").write_bytes(side)  # the CLI passes its RESULT path
    run_cli(["export", src / "result.json", "-f", "json", "-o", tmp_path / "f"])
    assert (tmp_path / "f" / "result.residuals.json").read_bytes() == side


def test_run_with_fits_returns_what_the_fit_files_hold(tmp_path: Path) -> None:
    """The fit reports come back from the export itself, equal to the written *.fit.json files (an
    independent read of the files); exact intrinsics (pinhole -> radtan) make no report."""
    result = make_result(("eucm", "pinhole", "eucm"))
    for fmt in ("opencv", "pixart-ros", "json"):
        paths, fits = export.run_with_fits(result, fmt, tmp_path / fmt)
        on_disk = [json.loads(p.read_text()) for p in paths if p.name.endswith(".fit.json")]
        assert fits == on_disk
        assert len(fits) == (0 if fmt == "json" else 2)  # the two eucm cameras
        assert export.run(result, fmt, tmp_path / f"{fmt}-again") == [
            tmp_path / f"{fmt}-again" / p.name for p in paths]


FIT_SOURCES = [
    ("eucm", [0.62, 1.1, 1190.0, 1195.0, 520.0, 380.0]),          # fisheye-like
    ("eucm", [0.066, 1.0, 1197.0, 1197.5, 517.9, 371.7]),         # the lab's lens
    ("kb", [612.5, 611.75, 514.25, 385.5, -0.021, 0.0034, -0.00052, 0.00011]),
    ("ucm", [0.3, 1203.5, 1205.25, 515.125, 386.5]),
    ("ds", [1203.5, 1205.25, 515.125, 386.5, -0.1, 0.55]),
    ("mei", [0.1, 0.01, -0.002, 0.0005, -0.0003, 0.0, 1203.5, 1205.25, 515.125, 386.5]),
]


@pytest.mark.parametrize("target", ["radtan", "pinhole"])
@pytest.mark.parametrize("source,values", FIT_SOURCES, ids=[f"{m}{i}" for i, (m, _) in enumerate(FIT_SOURCES)])
def test_fit_reaches_minpacks_minimum(source: str, values: list[float], target: str) -> None:
    """The export's fit (cameras/fit.py's own dense LM) against scipy's MINPACK ``lm`` (the solver it
    replaced) on the same grid, rays, start and Jacobian, for the two targets the export formats
    write: the same minimum, its cost within 1e-9 relative (or both below 1e-16 px^2: exact
    representations), so the fitted parameters and the reported errors are those MINPACK gave."""
    from scipy.optimize import least_squares as minpack

    rep = fitmod.fit("c", source, values, target, 1024, 768)
    src, tgt = cameras.get(source), cameras.get(target)
    uv = fitmod.grid(1024, 768, fitmod.FIT_GRID)
    rays, ok = src.unproject(np.asarray(values, dtype=float), uv)
    rays, uv = rays[ok], uv[ok]
    x0 = np.asarray(tgt.from_pinhole(*src.pinhole(np.asarray(values, dtype=float))), dtype=float)

    def res(p: np.ndarray) -> np.ndarray:
        return np.asarray((tgt.project(p, rays)[0] - uv).ravel())

    def jac(p: np.ndarray) -> np.ndarray:
        return np.asarray(tgt.project_jacobian(p, rays)[3].reshape(-1, len(x0)))

    ref = minpack(res, x0, jac=jac, method="lm", x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15,
                  max_nfev=2000)
    r = res(np.asarray(rep.target_values))
    ours, theirs = float(r @ r), float(ref.fun @ ref.fun)
    assert rep.success, rep.message
    assert ours <= theirs * (1 + 1e-9) + 1e-16, (ours, theirs)
