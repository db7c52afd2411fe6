"""The calibration result, ``result.json``: what every consumer of a calibration reads.

``rms_px`` everywhere is the root mean square of the per-point reprojection distance,
sqrt(mean(du^2 + dv^2)), as OpenCV reports it (visgeom's per-coordinate figure is smaller by sqrt(2)).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, field_validator

from pixart_cli.models.base import Matrix4, Matrix6, Provenance, Strict


class Gate(Strict):
    """One quality gate and how the calibration fared against it."""

    name: str = Field(description="gate name, e.g. max_rms_px, min_observations")
    value: float | None = Field(description="the measured figure (null when it could not be measured)")
    threshold: float = Field(description="the limit")
    passed: bool = Field(description="true when the figure is within the limit")
    camera: str | None = Field(None, description="camera the gate applies to, null for the whole rig")
    detail: str | None = Field(None, description="one-line explanation")


class Verdict(Strict):
    """Accepted or rejected, and why."""

    status: Literal["accepted", "rejected"] = Field(description="the verdict")
    gates: list[Gate] = Field(default_factory=list, description="every gate checked")
    failed: list[str] = Field(default_factory=list, description="names of the gates that failed")
    reason: str | None = Field(None, description="one-line summary of why it was rejected")


class Warning_(Strict):
    """Something the data cannot determine, or looks wrong, and what would fix it."""

    code: str = Field(description="stable identifier, e.g. alpha_beta_unobservable")
    message: str = Field(description="plain-language statement of the problem")
    advice: str | None = Field(None, description="what would fix it")
    cameras: list[str] = Field(default_factory=list, description="cameras concerned")


class ResultCamera(Strict):
    """One calibrated camera."""

    name: str = Field(description="camera name")
    camera_id: int | None = Field(description="bus camera id, null when the job has no rig")
    model: str = Field(description="camera model from the registry")
    params: list[str] = Field(default_factory=list, description="parameter names, registry order")
    values: list[float] = Field(description="intrinsics in registry order (visgeom's for eucm/ucm/mei)")
    sigma: list[float | None] = Field(
        description="one standard deviation per value; null where the data cannot determine it "
        "(or the value was held fixed)"
    )
    fixed: list[str] = Field(default_factory=list, description="parameters held fixed in the solve")
    image_width: int | None = Field(None, description="image width, px")
    image_height: int | None = Field(None, description="image height, px")
    T_ref_cam: Matrix4 = Field(description="maps camera-frame points into the reference frame, m")
    pose_covariance: Matrix6 | None = Field(
        None,
        description="6x6 covariance of the camera pose T_ref_cam, order [tx, ty, tz, rx, ry, rz], "
        "for the perturbation t <- t + dt, R <- Exp(dr) R in the reference frame "
        "(docs/conventions.md); null when the pose was held fixed",
    )
    position_sigma_m: list[float] | None = Field(
        None, description="sigma of the camera position along reference x, y, z, m"
    )
    rotation_sigma_rad: list[float] | None = Field(
        None, description="sigma of the camera rotation about reference x, y, z, rad"
    )
    relative_pose_covariance: Matrix6 | None = Field(
        None,
        description="6x6 covariance of the camera pose relative to the rig: the pose covariance with "
        "the common rigid motion of the whole rig removed (Result.relative_pose says which motions "
        "and in which metric; docs/conventions.md); same order and perturbation as pose_covariance; "
        "null when the camera's pose has no covariance or fewer than two cameras have one",
    )
    relative_position_sigma_m: list[float] | None = Field(
        None, description="sigma of the camera position relative to the rig, along reference x, y, z, m"
    )
    relative_rotation_sigma_rad: list[float] | None = Field(
        None, description="sigma of the camera rotation relative to the rig, about reference x, y, z, rad"
    )
    rms_px: float | None = Field(description="RMS per-point reprojection distance of this camera, px")
    n_observations: int = Field(description="board observations (camera, press) used")
    n_points: int = Field(0, description="board points used (after outlier rejection)")
    n_outliers: int = Field(0, description="points rejected as outliers")


class RelativePose(Strict):
    """How the cameras' relative pose covariances were computed (docs/conventions.md)."""

    definition: str = Field(description="one-line definition of the relative covariance")
    removed: list[str] = Field(
        description="rigid motions of the whole rig removed: tx ty tz rx ry rz (all six) or, for a "
        "frame tied to the floor by flat board poses, tx ty tz rz"
    )
    length_scale_m: float = Field(
        description="l of the alignment metric diag(1/m^2 per position axis, l^2 per rotation axis): "
        "RMS distance of the cameras from their centroid, m"
    )
    cameras: list[str] = Field(description="the cameras aligned together (those with a pose covariance)")


class Residual(Strict):
    """One reprojection residual (observed - projected), px."""

    press: int = Field(description="board pose (press) index")
    camera: str = Field(description="camera name")
    point: int = Field(description="board point (LED) index, 0-based")
    u: float = Field(description="observed u, px")
    v: float = Field(description="observed v, px")
    du: float = Field(description="observed - projected, u, px")
    dv: float = Field(description="observed - projected, v, px")
    outlier: bool = Field(False, description="rejected by the robust loss")


class BoardPose(Strict):
    """The solved pose of the board for one press."""

    press: int = Field(description="press index")
    T_ref_board: Matrix4 = Field(description="maps board points into the reference frame")
    session: str | None = Field(None, description="session the press came from")


class Correlation(Strict):
    """A pair of parameters whose estimates are strongly correlated."""

    a: str = Field(description="first parameter, camera.param")
    b: str = Field(description="second parameter, camera.param")
    r: float = Field(description="correlation coefficient")


class Convergence(Strict):
    """How the solver ended."""

    success: bool = Field(description="true when the solver converged")
    status: str = Field(description="converged, max_iterations, diverged, ...")
    message: str = Field("", description="solver message")
    iterations: int = Field(0, description="iterations taken (the final solve's)")
    iterations_all: int | None = Field(
        None, description="LM iterations of every solve the stage made for the result: each start tried, "
        "the EUCM beta check, weak-direction holds, re-solves (not the half solves of --cross-validate)")
    initial_cost: float | None = Field(None, description="0.5 * sum of squared whitened residuals at start")
    final_cost: float | None = Field(None, description="0.5 * sum of squared whitened residuals at end")
    seconds: float | None = Field(None, description="wall time of the solve, s")


class Result(Strict):
    """``result.json``: a calibration, its quality and its provenance."""

    schema_version: Literal["pixart.result/1"] = Field(description="format and major version")
    reference_frame: str = Field(
        description="what the reference frame is, e.g. 'rig frame, anchored by the pose priors' "
        "or 'camera cam00'"
    )
    rms_px: float | None = Field(description="overall RMS per-point reprojection distance, px")
    n_points: int = Field(0, description="points used")
    verdict: Verdict = Field(description="accepted or rejected, with the gates")
    warnings: list[Warning_] = Field(default_factory=list, description="what the data cannot determine")
    cameras: list[ResultCamera] = Field(description="the calibrated cameras")
    board_poses: list[BoardPose] = Field(default_factory=list, description="solved board poses")
    residuals: list[Residual] | None = Field(
        None, description="per-point residual table (null when written beside the result)"
    )
    residuals_file: str | None = Field(
        None, description="file beside the result holding the residuals: a bare file name (no folder)")
    worst_residuals: list[Residual] = Field(default_factory=list, description="the largest residuals")
    correlations: list[Correlation] = Field(default_factory=list, description="|r| > 0.95")
    convergence: Convergence = Field(description="how the solver ended")
    cross_validation: dict[str, Any] | None = Field(
        None, description="disagreement between calibrations from two halves of the presses"
    )
    relative_pose: RelativePose | None = Field(
        None, description="definition of the cameras' relative_pose_covariance (null when not computed)"
    )
    extra: dict[str, Any] = Field(default_factory=dict, description="further figures, documented in README")
    provenance: Provenance = Field(description="tool version, command line, input hashes")
    job: dict[str, Any] | None = Field(None, description="the job that produced the result, as solved")

    @field_validator("cameras")
    @classmethod
    def _unique_cameras(cls, value: list[ResultCamera]) -> list[ResultCamera]:
        """A camera's name names its exported files (its camera_id those of pixart-ros): two
        cameras of one name or id would overwrite each other's."""
        for key in ("name", "camera_id"):
            first: dict[Any, int] = {}
            for i, cam in enumerate(value):
                v = getattr(cam, key)
                if v is not None and v in first:
                    raise ValueError(f"cameras[{first[v]}] and cameras[{i}] have the same {key} "
                                     f"{v!r}; each camera needs its own")
                first.setdefault(v, i)
        return value

    @field_validator("residuals_file")
    @classmethod
    def _bare_name(cls, value: str | None) -> str | None:
        """Readers open it beside the result: a path that could lead elsewhere is refused."""
        if value is not None and (not value or value in (".", "..") or "/" in value or "\\" in value
                                  or "\x00" in value):
            raise ValueError(f"expected a bare file name beside the result, got {value!r}")
        return value


ARTIFACTS = [("result.v1", Result)]

_plain: dict[type, bool] = {}   # per row model: whether a row's fields, as stored, are its JSON dump


def _dumps_plainly(model: type[Strict]) -> bool:
    """Whether ``vars(row)`` of a ``model`` row (Residual, BoardPose) is what
    ``row.model_dump(mode="json")`` gives (plain fields, no serializer, computed field or extra;
    checked once per model on a validated row)."""
    if model not in _plain:
        probe: dict[str, Any] = ({"press": 1, "camera": "c", "point": 2, "u": 3.5, "v": -4.0, "du": 0.25,
                                  "dv": -1e-5, "outlier": True} if model is Residual else
                                 {"press": 1, "T_ref_board": [[1.0, 0.0, 0.0, 0.5]] + [[0.0] * 4] * 3,
                                  "session": "s"})
        row = model.model_validate(probe)
        _plain[model] = (not model.model_computed_fields and row.__pydantic_extra__ is None
                         and list(vars(row)) == list(model.model_fields)
                         and vars(row) == row.model_dump(mode="json") == probe)
    return _plain[model]


def rows_json(rows: list[Any], model: type[Strict] = Residual) -> list[dict[str, Any]]:
    """The JSON data of rows of ``model`` (Residual, BoardPose): each row's fields as they are (a
    16-camera night's 13,000 residual rows without a serializer walk: ~0.5 ms instead of ~9 ms),
    the same data as ``row.model_dump(mode="json")`` (their fields are numbers, strings, a bool
    and lists of numbers: no conversion); through pydantic for any row of another type. The
    dicts are the rows' own: serialise them, do not change them."""
    if _dumps_plainly(model) and all(type(r) is model for r in rows):
        return [vars(r) for r in rows]
    return [r.model_dump(mode="json") for r in rows]


def result_json(result: Result) -> dict[str, Any]:
    """``result.model_dump(mode="json")``, the residual rows and board poses by :func:`rows_json`
    (keys in the same order)."""
    rows = {k: (v, m) for k, v, m in (("residuals", result.residuals, Residual),
                                      ("board_poses", result.board_poses, BoardPose)) if v is not None}
    data = result.model_dump(mode="json", exclude=set(rows))
    return {k: rows_json(*rows[k]) if k in rows else data[k] for k in type(result).model_fields}


def summary_figures(result: Result) -> str:
    """For the summary line and the report: the relative position sigma range over the cameras and,
    with cross-validation, measured / predicted disagreement."""
    rel = [max(c.relative_position_sigma_m) for c in result.cameras if c.relative_position_sigma_m]
    parts = []
    if rel:
        parts.append(f"relative position sigma {1000 * min(rel):.1f}-{1000 * max(rel):.1f} mm")
    cv = result.cross_validation
    if cv:
        pr, jr = cv.get("position_ratio"), cv.get("projection_ratio")
        if pr is not None or jr is not None:
            parts.append("cross-validation measured/predicted "
                         + ", ".join(f"{k} {v:.2f}" for k, v in (("positions", pr), ("projections", jr))
                                     if v is not None))
    return ", ".join(parts)


DEFAULT_IMAGE = (1024, 768)   # the PixArt sensor, when neither the result nor its job says


def image_size(result: Result, cam: ResultCamera) -> tuple[int, int]:
    """(width, height) px of a camera: the result's, else its job's ir_data block, else 1024 x 768."""
    if cam.image_width and cam.image_height:
        return cam.image_width, cam.image_height
    for block in (result.job or {}).get("data", []):
        if isinstance(block, dict) and block.get("camera") == cam.name:
            w, h = block.get("image_width"), block.get("image_height")
            if isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0:
                return w, h
    return DEFAULT_IMAGE
