"""The data of a calibration problem as the solver core sees it (docs/solver_interface.md).

The solver knows nothing of files, rigs or visgeom keys: the solve stage builds a :class:`Problem`
from a job. Transforms are 4x4 homogeneous matrices ``X_out = R X_in + t`` (metres, radians).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)


@dataclass
class CameraVar:
    """The intrinsics of one camera.

    ``values`` (P,) initial values in the registry's parameter order of ``model``; ``fixed`` (P,)
    bool, True = held constant; optional soft prior ``prior_mean``/``prior_sigma`` (P,) (inf or nan
    sigma = no prior on that entry). Bounds come from ``cameras.get(model).bounds()``.
    """

    name: str
    model: str
    values: np.ndarray
    fixed: np.ndarray
    prior_mean: np.ndarray | None = None
    prior_sigma: np.ndarray | None = None


@dataclass
class PoseVar:
    """One 6-DoF transform (a visgeom 'global' transformation), ``T`` (4,4) with X_out = R X_in + t.

    Optional soft prior: residuals ``(t - t_p)/prior_sigma_m`` (3,) m and
    ``log(R_p^T R)/prior_sigma_rad`` (3,) rad. inf/nan sigma entries are ignored.
    With ``prior_rot_weight`` W (3,3) the rotation residual is instead
    ``W R_p log(R_p^T R) / prior_sigma_rad``, the error in the outer frame weighted by W (visgeom's
    transformation_prior: W = J_l(r_p), the left Jacobian of the prior's rotation vector).
    """

    name: str
    T: np.ndarray
    constant: bool = False
    prior_T: np.ndarray | None = None
    prior_sigma_m: np.ndarray | None = None
    prior_sigma_rad: np.ndarray | None = None
    prior_rot_weight: np.ndarray | None = None


@dataclass
class SequenceVar:
    """A visgeom sequence transformation: one pose per image index, ``T`` (K,4,4).

    With ``planar_z`` set, each pose is [x, y, theta] at height ``planar_z``: the board lies flat
    in the z = planar_z plane of the output frame, rotated by theta about the output z axis
    (R = Rz(theta) @ R0 where R0 is the initial rotation's tilt; see docs/solver.md), 3 DoF.
    """

    name: str
    T: np.ndarray
    constant: bool = False
    planar_z: float | None = None


@dataclass
class Link:
    """One factor of a transform chain: ``kind`` "pose" (index into Problem.poses) or "seq"
    (the block's sequence at each observation's frame); ``direct`` False = the inverse."""

    kind: str
    index: int
    direct: bool


@dataclass
class ObsBlock:
    """One data block: one camera, one chain, many point observations.

    X_cam = L1' o ... o Ln' (X_board), exactly one "seq" link. ``frame`` (M,) int sequence index,
    ``point`` (M,) int board point index, ``X`` (M,3) board points (board frame, m), ``uv`` (M,2)
    observed pixels, ``sigma`` (M,) standard error per coordinate, px.
    """

    camera: int
    chain: list[Link]
    seq: int
    frame: np.ndarray
    point: np.ndarray
    X: np.ndarray
    uv: np.ndarray
    sigma: np.ndarray


@dataclass
class Problem:
    """All variables and observations; ``loss`` "linear" | "huber" | "cauchy" on the whitened
    residual norm of each point, ``loss_scale`` in whitened units (sigmas)."""

    cameras: list[CameraVar]
    poses: list[PoseVar]
    sequences: list[SequenceVar]
    blocks: list[ObsBlock]
    loss: str = "linear"
    loss_scale: float = 3.0


@dataclass
class WeakDirection:
    """A unit direction in normalised (correlation-scaled) parameter space whose information
    ``eigenvalue`` is below a threshold; ``ratio`` = eigenvalue / largest eigenvalue;
    ``components`` (parameter name, coefficient), largest |coefficient| first."""

    eigenvalue: float
    ratio: float
    components: list[tuple[str, float]]
    level: str = "unobservable"   # "unobservable" | "poor" (global analysis) | "entangled"
                                  # (within one camera's intrinsics, conditional on the rest)


@dataclass
class SolveOptions:
    """Options of :func:`pixart_cli.solver.solve`."""

    max_iterations: int = 200
    ftol: float = 1e-10
    xtol: float = 1e-10
    gtol: float = 1e-10
    outlier_rejection: bool = True
    outlier_sigma: float = 5.0       # K: reject studentized residual norms > K robust sigmas; 0 = off
    max_outlier_rounds: int = 5
    # called after each accepted step with (iteration, cost); a callback that also takes the
    # keywords ``step`` (norm of the step) and ``damping`` (LM lambda after it) gets them too
    progress: Callable[..., None] | None = None
    null_ratio: float = 1e-10        # normalised eigenvalue ratio: direction unobservable
    poor_ratio: float = 1e-8         # normalised eigenvalue ratio: direction poorly determined
    intrinsic_ratio: float = 1e-4    # same, within one camera's intrinsics: "entangled"
    initial_damping: float = 1e-3
    compute_covariance: bool = True
    global_step_sigma: float | None = None   # converged when 3 steps in a row move the global
    #                                          parameters by less than this many of their joint sigma
    # LM's damping state (lambda, nu, small global steps in a row) to start from: a solve of a
    # problem at the end of an earlier one that stopped at max_iterations, given its
    # ``Solution.extra["lm_state"]``, takes the steps the earlier solve would have taken with more
    # iterations (outlier rejection must be off: ValueError otherwise)
    resume: tuple[float, float, int] | None = None


@dataclass
class Solution:
    """The outcome of :func:`pixart_cli.solver.solve` (docs/solver_interface.md)."""

    problem: Problem
    success: bool
    status: str
    message: str
    iterations: int
    initial_cost: float
    final_cost: float
    seconds: float
    residuals: list[np.ndarray]
    valid: list[np.ndarray]
    outlier: list[np.ndarray]
    sigma2: float
    param_names: list[str]
    covariance: np.ndarray
    weak_directions: list[WeakDirection]
    outlier_rounds: int = 0
    n_residuals: int = 0
    n_free: int = 0
    extra: dict = field(default_factory=dict)
    n_outliers: int = 0                                   # points rejected (sum of ``outlier``)
    outliers_per_camera: dict[str, int] = field(default_factory=dict)   # camera name -> rejected
