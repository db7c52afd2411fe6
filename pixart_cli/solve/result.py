"""The Result of a solution (result.json): cameras, residuals, warnings, gates and verdict,
relative poses, provenance and the solved job."""

from __future__ import annotations

import copy
import logging
from typing import Any

import numpy as np
import orjson
from pydantic import TypeAdapter

from pixart_cli import __version__, geometry
from pixart_cli.models.base import InputFile, Provenance
from pixart_cli.models.result import (
    BoardPose,
    Convergence,
    Gate,
    RelativePose,
    Residual,
    Result,
    ResultCamera,
    Verdict,
    Warning_,
)
from pixart_cli.solve import diagnose, locsigma, weak
from pixart_cli.solve import gates as gatesmod
from pixart_cli.solve import relative as relmod
from pixart_cli.solve.build import Mapping
from pixart_cli.solve.jobio import ParsedJob
from pixart_cli.solve.poses import camera_poses, floor_anchored, relative
from pixart_cli.solver import Problem, Solution

log = logging.getLogger(__name__)
_BOARD_POSES = TypeAdapter(list[BoardPose])

DEFAULT_MIN_OBSERVATIONS = 3
SIGMA2_RETRY = 1.5      # residual variance factor above which other starts are tried (stage) and noise is flagged
N_WORST = 20
GATES = ("min_observations", "max_camera_rms_px", "max_position_sigma_m") + gatesmod.NAMES


def assemble(pj: ParsedJob, sol: Solution, mp: Mapping, notes: list[tuple[int, str]], *,
             max_rms_px: float | None, gates: dict[str, Any], argv: list[str] | None,
             inputs: list[InputFile] | None, holds: list[weak.Hold] | None = None,
             iterations_all: int | None = None) -> Result:
    """The Result of a solution: cameras, residuals, warnings, verdict, provenance, solved job.
    ``holds``: parameters held for entangled directions (warnings and ``extra.determined``);
    ``iterations_all``: the LM iterations of every solve the stage made (``convergence``)."""
    problem = sol.problem
    poses = camera_poses(pj, problem, mp)
    rel = relative(pj, sol, poses)
    residuals, per_cam, d2all, outl = _residual_table(pj, sol, mp)
    cams_out = _camera_entries(pj, sol, mp, poses, rel, per_cam)
    warnings, determined, removed = _alpha_beta_notes(pj, sol, mp, notes, holds)
    hold_w, hold_d = weak.report(holds or [], sol)
    warnings += hold_w
    removed += hold_d
    min_obs = _min_observations(gates)
    warnings += _too_few_observations(cams_out, min_obs)
    warnings += _fit_warnings(pj, sol, mp, poses, notes, holds)
    d2 = d2all[~outl]   # du^2 + dv^2 of the points used
    rms = float(np.sqrt(d2.mean())) if len(d2) else None
    derived = _reference(pj)
    verdict = _gated_verdict(pj, sol, mp, poses, rms, cams_out, max_rms_px, min_obs, gates, derived)
    worst = [residuals[i] for i in _largest(d2all, N_WORST)]   # ties: table order
    ref = pj.job.reference_frame or derived
    used = [_used_frames(problem, si) for si in range(len(problem.sequences))]   # once, for both
    board = _board_poses(problem, mp, used)
    result = Result(
        schema_version="pixart.result/1", reference_frame=ref, rms_px=rms, n_points=len(d2),
        verdict=verdict, warnings=warnings, cameras=cams_out, board_poses=board, residuals=residuals,
        worst_residuals=worst, correlations=diagnose.correlations(sol), convergence=_convergence(sol, iterations_all),
        extra={"determined_combinations": determined, "determined": removed, "sigma2": _finite(sol.sigma2),
               "intrinsics_covariance": _intrinsics_covariance(pj, sol),
               "rms_per_coordinate_px": None if rms is None else rms / np.sqrt(2.0),
               "loss": pj.loss, "outlier_rounds": int(sol.outlier_rounds),
               "hold_tests": weak.tests(holds or [])},
        provenance=Provenance(tool_version=__version__, argv=list(argv or []), inputs=list(inputs or [])),
        job=None,
        relative_pose=None if rel is None else RelativePose(
            definition=relmod.DEFINITION, removed=list(rel.removed), length_scale_m=float(rel.ell),
            cameras=list(rel.names)))
    result.job = _solved_job(pj, problem, mp, used)
    loc = locsigma.table(pj, sol, poses, {k: problem.cameras[pk].values for k, pk in mp.cam.items()},
                         floor_anchored(pj))
    if loc is not None:
        result.extra["frame"], result.extra["localisation"] = loc["frame"], loc
    return result


def _largest(values: np.ndarray, k: int) -> list[int]:
    """Indices of the ``k`` largest values, largest first, ties in index order: the first ``k``
    of ``np.argsort(-values, kind="stable")``, sorting only those at or above the k-th largest
    (a 16-camera night's 13,000 residuals: ~0.85 -> ~0.15 ms); the whole sort with a NaN."""
    n = len(values)
    if n <= k or not np.all(np.isfinite(values)):
        return np.argsort(-values, kind="stable")[:k].tolist()
    top = np.flatnonzero(values >= np.partition(values, n - k)[n - k])   # ascending: ties in order
    return top[np.argsort(-values[top], kind="stable")][:k].tolist()


def _camera_entries(pj: ParsedJob, sol: Solution, mp: Mapping, poses: dict[int, tuple[np.ndarray, str | None]], rel: relmod.RelativePoses | None,
                    per_cam: dict[int, dict[str, Any]]) -> list[ResultCamera]:
    """One ResultCamera per job camera: values, sigmas (None for fixed, undetermined or
    unobservable parameters), pose and relative-pose uncertainty, residual statistics."""
    from pixart_cli import cameras as registry

    problem = sol.problem
    idx = diagnose.index_of(sol)
    sig = diagnose.sigmas(sol)
    weak_names = {n for w in sol.weak_directions if w.level == "unobservable"
                  for n, c in w.components if abs(c) > 0.3}
    rel_of = {k: i for i, k in enumerate(rel.cams)} if rel is not None else {}
    cams_out: list[ResultCamera] = []
    for k, spec in enumerate(pj.cams):
        pk = mp.cam.get(k)
        params = list(registry.info(spec.model).params)
        if pk is None:
            vals, fx = spec.values, np.ones(len(params), dtype=bool)
        else:
            vals, fx = problem.cameras[pk].values, np.asarray(problem.cameras[pk].fixed, dtype=bool)
        sg: list[float | None] = []
        for j, p in enumerate(params):
            key = f"{spec.name}.{p}"
            s = sig[idx[key]] if key in idx and not fx[j] else np.nan
            sg.append(None if not np.isfinite(s) or key in weak_names else float(s))
        T_ref_cam, pose_name = poses.get(k, (np.eye(4), None))
        cov6, pos_s, rot_s = _pose_uncertainty(sol, idx, pose_name)
        rcov = rpos = rrot = None
        if rel is not None and k in rel_of:
            B = rel.block(rel_of[k])
            rcov = B.tolist()
            rpos, rrot = relmod.sigmas(B)
        st = per_cam.get(k, {"rms": None, "obs": 0, "pts": 0, "out": 0})
        cams_out.append(ResultCamera(
            name=spec.name, camera_id=spec.camera_id, model=spec.model, params=params,
            values=[float(v) for v in vals], sigma=sg, fixed=[p for j, p in enumerate(params) if fx[j]],
            image_width=spec.width, image_height=spec.height, T_ref_cam=T_ref_cam.tolist(),
            pose_covariance=cov6, position_sigma_m=pos_s, rotation_sigma_rad=rot_s,
            relative_pose_covariance=rcov, relative_position_sigma_m=rpos, relative_rotation_sigma_rad=rrot,
            rms_px=st["rms"], n_observations=st["obs"], n_points=st["pts"], n_outliers=st["out"]))
    return cams_out


def _pose_uncertainty(sol: Solution, idx: dict[str, int], pose_name: str | None
                      ) -> tuple[list[list[float]] | None, list[float] | None, list[float] | None]:
    """The (6, 6) covariance of a camera's solved pose transform and its position and rotation
    sigmas; all None when the camera has no free pose or the covariance is not finite."""
    if pose_name is None or f"pose:{pose_name}.tx" not in idx:
        return None, None, None
    ii = [idx[f"pose:{pose_name}.{c}"] for c in ("tx", "ty", "tz", "rx", "ry", "rz")]
    C = np.asarray(sol.covariance)[np.ix_(ii, ii)]
    if not np.all(np.isfinite(C)):
        return None, None, None
    return (C.tolist(), np.sqrt(np.clip(np.diag(C)[:3], 0, None)).tolist(),
            np.sqrt(np.clip(np.diag(C)[3:], 0, None)).tolist())


def _alpha_beta_notes(pj: ParsedJob, sol: Solution, mp: Mapping, notes: list[tuple[int, str]],
                      holds: list[weak.Hold] | None
                      ) -> tuple[list[Warning_], list[dict[str, Any]], list[dict[str, Any]]]:
    """For each solved EUCM camera with an alpha/beta note: its warning, its determined
    combination (``extra.determined_combinations``) and the held beta (``extra.determined``)."""
    idx = diagnose.index_of(sol)
    sig = diagnose.sigmas(sol)
    note_of = dict(notes)
    warnings: list[Warning_] = []
    determined: list[dict[str, Any]] = []
    removed: list[dict[str, Any]] = []   # extra.determined: every direction removed by a hold
    for k, spec in enumerate(pj.cams):
        pk = mp.cam.get(k)
        if k not in note_of or pk is None:
            continue
        vals = sol.problem.cameras[pk].values
        a, b = float(vals[0]), float(vals[1])
        key = f"{spec.name}.alpha"
        s_ab = float(b * sig[idx[key]]) if key in idx and np.isfinite(sig[idx[key]]) else None
        w, d = diagnose.alpha_beta_warning(spec.name, note_of[k], a, b, s_ab)
        warnings.append(w)
        determined.append(d)
        test = next((h for h in holds or [] if h.camera == pk and h.source == "eucm_alpha_beta"), None)
        removed.append({"camera": spec.name, "model": spec.model,
                        "level": "unobservable" if note_of[k] == "alpha_zero" else "entangled",
                        "held": "beta", "held_value": b, "combination": d["name"],
                        "value": d["value"], "sigma": d["sigma"],
                        "direction": None,
                        "decided_by": "alpha_zero" if test is None else test.decided_by,
                        "chi2_rise": None if test is None else test.chi2_rise,
                        "chi2_limit": None if test is None else test.chi2_limit})
    return warnings, determined, removed


def _min_observations(gates: dict[str, Any]) -> int:
    mo = gates.get("min_observations")
    return DEFAULT_MIN_OBSERVATIONS if mo is None else int(mo)


def _too_few_observations(cams_out: list[ResultCamera], min_obs: int) -> list[Warning_]:
    return [Warning_(
        code="too_few_observations",
        message=f"{c.name}: only {c.n_observations} board observations (need {min_obs}); its "
                "intrinsics and pose are not determined by the data",
        advice="drive the board under this camera (tilted and flat poses across its image), "
               "or check that the camera is alive", cameras=[c.name])
        for c in cams_out if c.n_observations < min_obs]


def _fit_warnings(pj: ParsedJob, sol: Solution, mp: Mapping, poses: dict[int, tuple[np.ndarray, str | None]],
                  notes: list[tuple[int, str]], holds: list[weak.Hold] | None) -> list[Warning_]:
    """Warnings on the fit: focal length against the board height, residuals above the stated
    noise, weak directions not already explained by an alpha/beta note or a hold."""
    problem = sol.problem
    pose_of = {pk: poses[k][1] for k, pk in mp.cam.items() if k in poses and poses[k][1]}
    sizes = {pk: (pj.cams[k].width, pj.cams[k].height) for k, pk in mp.cam.items()}
    warnings = list(diagnose.focal_height(problem, sol, pose_of, sizes))  # type: ignore[arg-type]
    if np.isfinite(sol.sigma2) and sol.sigma2 > SIGMA2_RETRY:
        warnings.append(Warning_(
            code="residuals_exceed_noise",
            message=f"the residuals are {np.sqrt(sol.sigma2):.2f} times the stated point errors "
                    f"(variance factor {sol.sigma2:.3g}); sigmas are scaled up by it",
            advice="check the point standard errors, outliers and the camera model; a wrong local "
                   "minimum shows this too: give better pose guesses or --init-from an earlier result",
            cameras=[]))
    explained = {f"{pj.cams[k].name}.{p}" for k, _ in notes for p in ("alpha", "beta")}
    explained |= weak.explained(holds or [])
    return warnings + diagnose.weak_warnings(sol, explained)


def _gated_verdict(pj: ParsedJob, sol: Solution, mp: Mapping, poses: dict[int, tuple[np.ndarray, str | None]], rms: float | None,
                   cams_out: list[ResultCamera], max_rms_px: float | None, min_obs: int,
                   gates: dict[str, Any], derived: str) -> Verdict:
    """The verdict over every gate: convergence, rms and per-camera gates, then those of
    solve.gates (outliers, principal point, priors, noise, reference frame)."""
    verdict = _verdict(rms, cams_out, sol, max_rms_px, min_obs, gates)
    verdict.gates += (gatesmod.outlier_gates(cams_out, gates) + gatesmod.principal_point_gates(cams_out, gates)
                      + gatesmod.prior_gates(pj, sol, mp, poses, gates)
                      + gatesmod.noise_gate(pj, sol, gates)
                      + gatesmod.frame_gate(pj, sol, mp, pj.job.reference_frame, derived, gates))
    return finish_verdict(verdict)


def _convergence(sol: Solution, iterations_all: int | None) -> Convergence:
    return Convergence(success=bool(sol.success), status=str(sol.status),
                       message=str(sol.message), iterations=int(sol.iterations),
                       iterations_all=iterations_all,
                       initial_cost=_finite(sol.initial_cost), final_cost=_finite(sol.final_cost),
                       seconds=_finite(sol.seconds))


def _intrinsics_covariance(pj: ParsedJob, sol: Solution) -> dict[str, list[list[float]]]:
    """Per camera the (P, P) covariance of its intrinsics in registry order; rows and columns of
    fixed or undetermined parameters are 0."""
    from pixart_cli import cameras as registry

    idx = diagnose.index_of(sol)
    cov = np.asarray(sol.covariance, dtype=float)
    out: dict[str, list[list[float]]] = {}
    for spec in pj.cams:
        names = [f"{spec.name}.{p}" for p in registry.info(spec.model).params]
        rows = [idx.get(n, -1) for n in names]
        if all(r < 0 for r in rows):
            continue
        C = np.zeros((len(rows), len(rows)))
        for a, ra in enumerate(rows):
            for b, rb in enumerate(rows):
                if ra >= 0 and rb >= 0 and np.isfinite(cov[ra, rb]):
                    C[a, b] = cov[ra, rb]
        out[spec.name] = C.tolist()
    return out


def _finite(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if np.isfinite(v) else None


def _reference(pj: ParsedJob) -> str:
    anchored = [p.name for p in pj.poses.values() if p.constant]
    priors = [p.name for p in pj.poses.values() if p.prior_T is not None]
    floor = [s.name for s in pj.seqs.values() if s.height_m is not None]
    parts = []
    if floor:
        parts.append(f"floor plane of the board poses ({', '.join(floor)})")
    if priors:
        parts.append("the pose priors")
    if anchored:
        parts.append(f"constant transforms {', '.join(anchored)}")
    if not parts:
        first = pj.cams[pj.blocks[0].camera].name
        return f"output frame of the board sequence (camera {first} when its chain has no other transform)"
    return "rig frame, anchored by " + " and ".join(parts)


def _verdict(rms: float | None, cams: list[ResultCamera], sol: Solution, max_rms_px: float | None,
             min_obs: int, gates: dict[str, Any]) -> Verdict:
    conv = (f"solver status {sol.status} after {int(sol.iterations)} iterations"
            + ("" if sol.success else f": did not converge ({sol.message})"))
    out: list[Gate] = [Gate(name="convergence", value=1.0 if sol.success else 0.0, threshold=1,
                            passed=bool(sol.success), detail=conv)]
    if max_rms_px is not None:
        out.append(Gate(name="max_rms_px", value=rms, threshold=max_rms_px,
                        passed=rms is not None and rms <= max_rms_px))
    for c in cams:
        out.append(Gate(name="min_observations", value=c.n_observations, threshold=min_obs,
                        passed=c.n_observations >= min_obs, camera=c.name))
        lim = gates.get("max_camera_rms_px")
        if lim is not None:
            out.append(Gate(name="max_camera_rms_px", value=c.rms_px, threshold=lim, camera=c.name,
                            passed=c.rms_px is not None and c.rms_px <= lim))
        lim = gates.get("max_position_sigma_m")
        if lim is not None and c.position_sigma_m is not None:
            v = max(c.position_sigma_m)
            out.append(Gate(name="max_position_sigma_m", value=v, threshold=lim, camera=c.name,
                            passed=v <= lim))
    return finish_verdict(Verdict(status="accepted", gates=out))


def finish_verdict(v: Verdict) -> Verdict:
    """Status, failed gate names and the one-line reason from ``v.gates`` (after adding gates)."""
    bad = [g for g in v.gates if not g.passed]
    v.failed = sorted({g.name for g in bad})
    v.status = "rejected" if bad else "accepted"
    v.reason = reason(bad) if bad else None
    return v


def reason(bad: list[Gate]) -> str:
    """The failed gates in one line, one clause per gate name: ``outliers 18 % > 5 %; pose guess
    cam00, cam01 6.7-9.9 sigma > 5 sigma (camera_id swapped?)``; the overall gate first."""
    parts: list[str] = []
    for name in dict.fromkeys(g.name for g in bad):
        group = sorted((g for g in bad if g.name == name), key=lambda g: g.camera is not None)
        if len(group) == 1 or group[0].camera is None:
            rest = sorted(group[1:], key=lambda g: -(g.value or 0))
            more = ", ".join(f"{g.camera} " + ("n/a" if g.value is None else f"{100 * g.value:.0f} %"
                                               if name == "max_outlier_fraction" else f"{g.value:.3g}")
                             for g in rest[:4])
            parts.append(gate_text(group[0]) + (f" ({more}{', ...' if len(rest) > 4 else ''})" if more else ""))
            continue
        vals = [g.value for g in group if g.value is not None]
        text = gate_text(group[0]).replace(f" {group[0].camera}", " " + ", ".join(g.camera or "" for g in group), 1)
        if len(vals) > 1 and name != "max_outlier_fraction":
            first = f"{group[0].value:.3g}" if group[0].value is not None else "n/a"
            text = text.replace(f" {first}", f" {min(vals):.3g}-{max(vals):.3g}", 1)
        parts.append(text)
    return "; ".join(parts)


def gate_text(g: Gate) -> str:
    """One failed gate in a few words: ``outliers cam01 18 % > 5 %``, ``pose guess cam03 41 sigma > 5``."""
    if g.name == "convergence":
        return f"convergence: {g.detail}"
    cam = f" {g.camera}" if g.camera else ""
    if g.name == "max_frame_sigma" and g.value is None and g.detail:   # an anchor is missing: no sigma
        return f"reference frame: {g.detail}"
    if g.name == "max_outlier_fraction":
        v = "n/a" if g.value is None else f"{100 * g.value:.0f} %"
        return f"outliers{cam} {v} > {100 * g.threshold:.0f} %"
    label = {"max_prior_sigma": "pose guess", "max_noise_ratio": "residuals/noise",
             "max_crossval_ratio": "cross-validation measured/predicted",
             "max_frame_sigma": "reference frame", "max_prior_rotation_rad": "pose guess rotation",
             "max_principal_point_off_px": "principal point off the sensor by"}.get(g.name, g.name)
    v = "n/a" if g.value is None else f"{g.value:.3g}"
    unit = " sigma" if g.name in ("max_prior_sigma", "max_frame_sigma") else ""
    text = f"{label}{cam} {v}{unit} > {g.threshold:g}{unit}"
    if g.name == "max_crossval_ratio" and g.detail and "did not converge" in g.detail:
        stuck = "half" + g.detail.split("; half", 1)[1].split(":", 1)[0]
        text = (f"{text} ({stuck})" if g.value is None or g.value > g.threshold
                else f"{label} {v}, {stuck}")
    elif g.name == "max_prior_rotation_rad":
        text += " (degrees?)"
    elif g.name == "max_prior_sigma" and g.detail and "likely cause: " in g.detail:
        text += " (" + g.detail.split("likely cause: ", 1)[1].split(":", 1)[0] + ")"
    return text


_ROW_FIELDS = ("press", "camera", "point", "u", "v", "du", "dv", "outlier")
_fast_rows: bool | None = None   # whether _residual_rows may set the rows' attributes itself


def _rows_like_construct() -> bool:
    """Whether a Residual built by :func:`_residual_rows`'s fast path is the one
    ``Residual.model_construct`` builds (checked once: same attributes, fields set and dump)."""
    global _fast_rows
    if _fast_rows is None:
        vals: dict[str, Any] = dict(zip(_ROW_FIELDS, (1, "c", 2, 3.0, 4.0, 0.5, -0.5, True), strict=True))
        ref = Residual.model_construct(**vals)
        try:
            fast = _residual_rows([1], ["c"], [2], [3.0], [4.0], [0.5], [-0.5], [True], fast=True)[0]
            _fast_rows = (Residual.__pydantic_post_init__ is None and fast.__dict__ == ref.__dict__
                          and list(fast.__dict__) == list(ref.__dict__)
                          and fast.__pydantic_fields_set__ == ref.__pydantic_fields_set__
                          and fast.__pydantic_extra__ == ref.__pydantic_extra__
                          and fast.__pydantic_private__ == ref.__pydantic_private__
                          and fast.model_dump(mode="json") == ref.model_dump(mode="json") == vals)
        except (AttributeError, TypeError):
            _fast_rows = False
    return _fast_rows


def _residual_rows(press: list[int], camera: list[str], point: list[int], u: list[float],
                   v: list[float], du: list[float], dv: list[float], outlier: list[bool],
                   fast: bool | None = None) -> list[Residual]:
    """Residual rows from columns, not validated (the solver's own numbers; the Result they go
    into is): what ``Residual.model_construct`` makes, without its per-call walk over the fields
    (13,000 rows of a 16-camera night: ~0.01 s instead of ~0.05 s). Falls back to model_construct
    if this pydantic lays a model out otherwise (:func:`_rows_like_construct`)."""
    cols = (press, camera, point, u, v, du, dv, outlier)
    if not (fast if fast is not None else _rows_like_construct()):
        return [Residual.model_construct(**dict(zip(_ROW_FIELDS, row, strict=True)))
                for row in zip(*cols, strict=True)]
    new, setattr_ = Residual.__new__, object.__setattr__
    fields = frozenset(_ROW_FIELDS)   # every field is set; each row gets its own set, as in model_construct
    out: list[Residual] = []
    append = out.append
    for f, c, k, x, y, dx, dy, o in zip(*cols, strict=True):
        r = new(Residual)
        setattr_(r, "__dict__", {"press": f, "camera": c, "point": k, "u": x, "v": y, "du": dx, "dv": dy,
                                 "outlier": o})
        setattr_(r, "__pydantic_fields_set__", set(fields))
        setattr_(r, "__pydantic_extra__", None)
        setattr_(r, "__pydantic_private__", None)
        append(r)
    return out


def _residual_table(pj: ParsedJob, sol: Solution, mp: Mapping
                    ) -> tuple[list[Residual], dict[int, dict[str, Any]], np.ndarray, np.ndarray]:
    """The residual rows (valid points, block order), per job camera its rms, observations,
    points and outliers, and per row du^2 + dv^2 and whether it is an outlier."""
    cols: list[list[Any]] = [[] for _ in _ROW_FIELDS]
    d2s: list[np.ndarray] = []
    outs: list[np.ndarray] = []
    acc: dict[int, dict[str, Any]] = {}
    for bi, jb in enumerate(mp.block):
        blk = sol.problem.blocks[bi]
        cam = pj.blocks[jb].camera
        res = np.asarray(sol.residuals[bi])
        ok = np.asarray(sol.valid[bi], dtype=bool)
        out = np.asarray(sol.outlier[bi], dtype=bool)
        a = acc.setdefault(cam, {"d2": [], "frames": [], "out": 0})
        m = np.flatnonzero(ok)
        frame, om = np.asarray(blk.frame)[m], out[m]
        d2 = res[m, 0] ** 2 + res[m, 1] ** 2
        for col, values in zip(cols, (frame.tolist(), [pj.cams[cam].name] * len(m),
                                      np.asarray(blk.point)[m].tolist(), blk.uv[m, 0].tolist(),
                                      blk.uv[m, 1].tolist(), res[m, 0].tolist(), res[m, 1].tolist(),
                                      om.tolist()), strict=True):
            col.extend(values)
        d2s.append(d2)
        outs.append(om)
        a["out"] += int(om.sum())
        a["d2"].append(d2[~om])
        a["frames"].append(frame[~om])
    per: dict[int, dict[str, Any]] = {}
    for k, v in acc.items():
        d2 = np.concatenate(v["d2"])
        per[k] = {"rms": float(np.sqrt(np.mean(d2))) if len(d2) else None,
                  "obs": len(np.unique(np.concatenate(v["frames"]))), "pts": len(d2), "out": v["out"]}
    d2all = np.concatenate(d2s) if d2s else np.zeros(0)
    outall = np.concatenate(outs) if outs else np.zeros(0, dtype=bool)
    c_f, c_cam, c_k, c_u, c_v, c_du, c_dv, c_out = cols
    return _residual_rows(c_f, c_cam, c_k, c_u, c_v, c_du, c_dv, c_out), per, d2all, outall


def _used_frames(problem: Problem, si: int) -> list[int]:
    """The frames (presses) of sequence ``si`` some block observes, ascending."""
    frames = [np.asarray(blk.frame, dtype=int) for blk in problem.blocks if blk.seq == si]
    out: list[int] = np.unique(np.concatenate(frames)).tolist() if frames else []
    return out


def _board_poses(problem: Problem, mp: Mapping, used: list[list[int]] | None = None) -> list[BoardPose]:
    """Every sequence's solved poses by press (a job of several sessions has one sequence per
    mount, floor or free, indexed by the same press numbers). ``used``: each sequence's
    :func:`_used_frames`, when known."""
    out: dict[int, dict[str, Any]] = {}
    for si, seq in enumerate(problem.sequences):
        seen = [f for f in (used[si] if used is not None else _used_frames(problem, si)) if f not in out]
        for f, T in zip(seen, np.asarray(seq.T)[seen].tolist(), strict=True):
            out[f] = {"press": f, "T_ref_board": T}
    return _BOARD_POSES.validate_python([out[f] for f in sorted(out)])   # validated at once


def _solved_job(pj: ParsedJob, problem: Problem, mp: Mapping, used_frames: list[list[int]] | None = None
                ) -> dict[str, Any]:
    """The job with the solved values as initial values and the SAME problem: every prior keeps its
    original mean (``prior_value`` written where ``value`` changes), sequences get ``prior: true``
    and one value per index, ``null`` for an index the solve did not use (no initial pose: "not
    solved, initialise"), so re-solving it starts at this solution. ``used_frames``: each
    sequence's :func:`_used_frames`, when known."""
    job = _json_copy(pj.raw)
    six = [n for n in mp.pose if pj.poses[n].fmt not in (7, 12)]   # all 6-number poses at once
    rt6 = dict(zip(six, geometry.T_to_rt(np.array([problem.poses[mp.pose[n]].T for n in six])).tolist()
                   if six else [], strict=True))
    for k, c in enumerate(job.get("cameras", [])):
        pk = mp.cam.get(k)
        if pk is not None:
            spec = pj.cams[k]
            if spec.prior_sigma is not None and c.get("prior_value") is None:
                c["prior_value"] = list(c["value"])
            c["value"] = [float(v) for v in problem.cameras[pk].values]
    for t in job.get("transformations", []):
        name = t.get("name")
        if name in mp.pose:
            spec_p = pj.poses[name]
            if spec_p.prior_T is not None and t.get("prior_value") is None:
                t["prior_value"] = list(t["value"])   # the prior's mean was the initial value
            t["value"] = (rt6[name] if name in rt6   # format_transform(T, 6), row by row
                          else geometry.format_transform(problem.poses[mp.pose[name]].T, spec_p.fmt))
            t["prior"] = True
        elif name in mp.seq:
            si = mp.seq[name]
            seq = problem.sequences[si]
            used = used_frames[si] if used_frames is not None else _used_frames(problem, si)
            fmt = 3 if seq.planar_z is not None else 6
            vals: list[list[float] | None] = [None] * len(seq.T)
            if fmt == 6 and used:   # every used frame at once (format_transform's 6 numbers)
                for f, rt in zip(used, geometry.T_to_rt(np.asarray(seq.T)[used]).tolist(), strict=True):
                    vals[f] = rt
            else:
                for f in used:
                    try:
                        vals[f] = geometry.format_transform(seq.T[f], fmt)
                    except ValueError:
                        vals[f] = geometry.format_transform(seq.T[f], 6)
            t["value"] = vals
            t["prior"] = True
    return job


def _json_copy(raw: Any) -> Any:
    """A deep copy of JSON data (a job as read): an orjson round trip (~8x faster than
    ``copy.deepcopy`` on a 16-camera job); ``copy.deepcopy`` when the round trip does not give
    back data equal to ``raw`` or cannot serialise it (tuples, NaN, keys that are not strings,
    integers beyond 64 bits, other types)."""
    try:
        out = orjson.loads(orjson.dumps(raw))
    except TypeError:   # orjson.JSONEncodeError is a TypeError
        return copy.deepcopy(raw)
    return out if out == raw else copy.deepcopy(raw)
