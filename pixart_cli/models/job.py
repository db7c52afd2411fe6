"""The visgeom calibration job (``job.json``), as visgeom reads it, plus optional extensions.

A job has three arrays (REFERENCE.md section 4): ``transformations``, ``cameras`` and ``data``.
Every key visgeom reads is accepted unchanged; the extensions (all optional, documented in
docs/job_solve.md) are: per-parameter ``fixed`` and ``values_sigma`` (intrinsic priors) on a camera,
any registry model as camera ``type``, ``prior_sigma_m`` / ``prior_sigma_rad`` (per-axis soft pose
prior) on a transformation, ``height_m`` on a sequence (board poses flat on the floor, 3-value
``[x, y, theta]`` format), ``loss`` / ``loss_scale`` on the job, ``image_width`` / ``image_height``
on a camera, ``null`` points and per-point ``stderr`` in ``ir_data`` data files.

Data files of ``ir_data`` blocks (one per block, or shared): a JSON array, one entry per frame
(sequence index), each a list of ``{camera, points: [[u, v] | null, ...], stderr?: [s | null, ...]}``.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import ConfigDict, Field, field_validator

from pixart_cli.models.base import Strict
from pixart_cli.solver.losses import LOSSES

Number = float
SigmaSpec = float | Annotated[list[float], Field(min_length=3, max_length=3)]


class Transformation(Strict):
    """One entry of ``transformations``: a global 6-DoF transform or a sequence (one per index)."""

    name: str = Field(min_length=1, description="unique transformation name")
    global_: bool = Field(alias="global", description="true = one transform; false = a sequence, "
                          "one transform per image / press index")
    constant: bool = Field(False, description="held fixed (visgeom requires prior: true then)")
    prior: bool = Field(False, description="true = 'value' gives the initial value (visgeom)")
    value: list[float] | list[list[float] | None] | None = Field(
        None, description="3 [x, y, theta], 6 [t, rotvec], 7 [t, qx, qy, qz, qw] or 12 (3x4 [R|t]) "
        "numbers; for a sequence also a list of such values, one per index (extension: null = not "
        "solved, initialise this index from the data)")
    prior_sigma_m: SigmaSpec | None = Field(
        None, description="extension: soft prior on the position, sigma m (one or per output axis)")
    prior_sigma_rad: SigmaSpec | None = Field(
        None, description="extension: soft prior on the rotation, sigma rad (one or per output axis)")
    prior_value: list[float] | None = Field(
        None, description="extension: mean of the soft prior when it differs from the initial 'value'")
    height_m: float | None = Field(
        None, description="extension, sequences only: every pose lies flat at this height (z) of the "
        "output frame, 3 DoF [x, y, theta] each (board on the floor-riding robot)")
    unused: list[int] | None = Field(
        None, description="extension, sequences only: indices whose value is only a start (not solved; "
        "pixart solve initialises them from the data, as for null; written instead of null so that "
        "visgeom can read the value list)")

    @field_validator("prior_sigma_m", "prior_sigma_rad")
    @classmethod
    def _positive(cls, value: SigmaSpec | None) -> SigmaSpec | None:
        if value is None:
            return value
        vals = value if isinstance(value, list) else [value]
        if any(v <= 0 for v in vals):
            raise ValueError("sigmas must be > 0")
        return value


class JobCamera(Strict):
    """One entry of ``cameras``."""

    name: str = Field(min_length=1, description="unique camera name")
    type: str = Field(description="camera model: eucm, ucm, mei (visgeom) or any registry model")
    constant: bool = Field(False, description="hold every intrinsic fixed")
    value: list[float] = Field(description="intrinsics in the model's parameter order")
    fixed: list[str] = Field(default_factory=list, description="extension: parameter names held fixed")
    values_sigma: list[float | None] | None = Field(
        None, description="extension: soft prior sigma per intrinsic (null or 0 = no prior), prior mean = value")
    prior_value: list[float] | None = Field(
        None, description="extension: mean of the values_sigma prior when it differs from 'value' "
        "(a solved job keeps the original prior)")
    image_width: int | None = Field(None, gt=0, description="extension: image width, px")
    image_height: int | None = Field(None, gt=0, description="extension: image height, px")
    camera_id: int | None = Field(None, description="extension: bus camera id")


class ChainLink(Strict):
    """One factor of a ``transform_chain``."""

    name: str = Field(description="a declared transformation")
    direct: bool = Field(True, description="false = use the inverse of the transformation")


class BoardObject(Strict):
    """The calibration object of a data block."""

    model_config = ConfigDict(extra="allow", allow_inf_nan=False, populate_by_name=True)

    type: str | None = Field(None, description="object type (visgeom writes 'checkboard'; unread)")
    rows: int | None = Field(None, gt=0, description="checkerboard inner corner rows")
    cols: int | None = Field(None, gt=0, description="checkerboard inner corner columns")
    size: float | None = Field(None, gt=0, description="checkerboard square size")
    points: list[Annotated[list[float], Field(min_length=2, max_length=3)]] | None = Field(
        None, description="ir_data: board points [x, y(, z)], board frame")
    corner_ul: int | None = Field(None, description="index of the upper-left corner point")
    corner_ur: int | None = Field(None, description="index of the upper-right corner point")
    corner_bl: int | None = Field(None, description="index of the bottom-left corner point")
    corner_br: int | None = Field(None, description="index of the bottom-right corner point")


class ImageList(Strict):
    """``images`` of an images block: file names ``prefix + name``."""

    prefix: str = Field("", description="path prefix (relative to the job folder, then the cwd)")
    names: list[str] = Field(description="image file names, one per sequence index")


class _ObsBlockBase(Strict):
    camera: str = Field(description="a declared camera")
    transform_chain: list[ChainLink] = Field(min_length=1, description="maps board points into the camera")
    init: str = Field("none", description="the chain transform this block initialises, or 'none'")
    parameters: list[Any] | dict[str, Any] = Field(default_factory=list, description="flags (unused)")
    object: BoardObject = Field(description="calibration object")


class ImagesBlock(_ObsBlockBase):
    """Checkerboard images, detected with OpenCV."""

    type: Literal["images"]
    images: ImageList = Field(description="image files")


class IrDataBlock(_ObsBlockBase):
    """Precomputed points from a data file."""

    type: Literal["ir_data"]
    data_file: str = Field(description="JSON array of frames (relative: job folder, then the cwd)")
    image_width: int | None = Field(None, gt=0, description="image width, px")
    image_height: int | None = Field(None, gt=0, description="image height, px")


class PixartIrDataBlock(IrDataBlock):
    """Extension: an ir_data block visgeom skips (it ignores block types it does not know) and
    pixart reads as ir_data: observations whose board pose visgeom cannot start (docs/visgeom.md)."""

    type: Literal["pixart_ir_data"]  # type: ignore[assignment]


class TransformationPriorBlock(Strict):
    """A soft prior on a transformation's initial value."""

    type: Literal["transformation_prior"]
    transform: str = Field(description="a declared global transformation")
    stiffness: Annotated[list[float], Field(min_length=6, max_length=6)] = Field(
        description="[tx, ty, tz, rx, ry, rz] weights, ~1/sigma (pixel-equivalent)")
    weighting: Literal["visgeom", "log"] | None = Field(
        None, description="extension: 'visgeom' (default) weights the translation error and "
        "J_l(r_p) log(R R_p^T) per output axis as visgeom does; 'log' whitens log(R_p^T R) per axis of "
        "the prior's own frame (docs/job_solve.md)")


class OtherBlock(Strict):
    """A block visgeom knows but this tool does not solve (e.g. odometry): accepted by validation,
    rejected by ``pixart solve`` with a 'not supported' error."""

    model_config = ConfigDict(extra="allow", allow_inf_nan=False, populate_by_name=True)

    type: Literal["odometry"]


DataBlock = Annotated[ImagesBlock | IrDataBlock | PixartIrDataBlock | TransformationPriorBlock | OtherBlock,
                      Field(discriminator="type")]


class JobMark(Strict):
    """Extension: a board pose whose board point ``point_m`` sat on the marked floor point
    (``x_m``, ``y_m``) of the reference frame (``pixart job --mark``, the rig's ``floor_marks``);
    two or more fix the frame's x, y and yaw (docs/plan.md)."""

    sequence: str = Field(description="a declared sequence transformation")
    index: int = Field(ge=0, description="the sequence index (press)")
    point_m: Annotated[list[float], Field(min_length=3, max_length=3)] = Field(
        description="the board point on the mark (the board centre), board frame, m")
    x_m: float = Field(description="x of the mark in the reference frame, m")
    y_m: float = Field(description="y of the mark in the reference frame, m")
    sigma_m: float = Field(gt=0, description="placement error, 1 sigma per horizontal axis, m")


class Job(Strict):
    """A visgeom job (``transformations``, ``cameras``, ``data``) with pixart extensions."""

    transformations: list[Transformation] = Field(description="global transforms and sequences")
    cameras: list[JobCamera] = Field(description="cameras and their intrinsics")
    data: list[DataBlock] = Field(description="data blocks, in order")
    loss: Literal[LOSSES] | None = Field(  # type: ignore[valid-type]
        None, description="extension: robust loss on each point's whitened residual norm")
    loss_scale: float | None = Field(None, gt=0, description="extension: loss scale, sigmas")
    comment: str | None = Field(None, description="extension: free text")
    notes: list[str] | None = Field(None, description="extension: what the writer changed or moved for "
                                    "visgeom (e.g. observations in pixart_ir_data blocks), one line each")
    reference_frame: str | None = Field(None, description="extension: what the reference frame is")
    floor_marks: list[JobMark] | None = Field(
        None, description="extension: presses on marked floor points, which fix the frame's x, y and yaw")


ARTIFACTS = [("job.visgeom", Job)]
