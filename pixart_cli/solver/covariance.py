"""Covariance of the free global parameters at the solution (docs/solver.md).

``Cov = sigma2 * S^+`` where ``S = Hgg - Hgb Hbb^-1 Hbg`` is the information of the global
parameters with the board poses marginalised (Schur complement, undamped, IRLS weights and outlier
mask of the final iteration), ``sigma2 = 2 cost / (m - n)`` (m residuals used, n free parameters
including board poses; NaN when m <= n). The pseudo-inverse is taken in normalised
(correlation-scaled) coordinates and drops the directions whose eigenvalue ratio is below
``null_ratio``; the parameters that take part in such a direction (component >= 0.05) or carry no
information have NaN covariance rows and columns, as their variance is unbounded.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from pixart_cli.solver.evaluation import Evaluation, point_weights
from pixart_cli.solver.layout import Layout
from pixart_cli.solver.normal import assemble
from pixart_cli.solver.observability import MIN_COMPONENT, analyse, intrinsic_entanglements
from pixart_cli.solver.problem import SolveOptions, WeakDirection

log = logging.getLogger(__name__)


@dataclass
class CovarianceResult:
    covariance: np.ndarray
    sigma2: float
    weak: list[WeakDirection]
    unobservable: list[str]
    information: np.ndarray


def reduced_information(layout: Layout, ev: Evaluation, active: list[np.ndarray]) -> np.ndarray:
    """Schur-reduced (F,F) information matrix at an evaluation."""
    w = point_weights(layout.problem, ev, active)
    ne = assemble(layout, ev.blocks, w, ev.prior, ev.groups)
    S, _, _ = ne.schur(0.0, None, pinv_blocks=True)
    return 0.5 * (S + S.T)


def covariance_and_observability(layout: Layout, ev: Evaluation, active: list[np.ndarray],
                                 options: SolveOptions) -> CovarianceResult:
    """Scaled covariance, sigma2 and weak directions; see the module docstring."""
    F = layout.n_global
    S = reduced_information(layout, ev, active)
    m = 2 * ev.n_valid + len(ev.prior.r)
    n = F + layout.n_board
    sigma2 = 2.0 * ev.cost / (m - n) if m > n else float("nan")
    an = analyse(S, layout.names, options.null_ratio, options.poor_ratio)
    cov = np.zeros((F, F))
    bad = ~an.informed.copy()
    idx = np.flatnonzero(an.informed)
    if len(idx):
        wmax = float(an.w[-1]) if len(an.w) else 0.0
        keep = an.w > options.null_ratio * wmax
        V = an.V[:, keep]
        Cn = (V / an.w[keep]) @ V.T
        s = an.scale[idx]
        cov[np.ix_(idx, idx)] = Cn / np.outer(s, s)
        for k in np.flatnonzero(~keep):
            bad[idx[np.abs(an.V[:, k]) >= MIN_COMPONENT]] = True
    cov = cov * sigma2
    cov[bad, :] = np.nan
    cov[:, bad] = np.nan
    unobs = [layout.names[i] for i in np.flatnonzero(bad)]
    groups = [layout.cam_offset[c] + np.arange(len(f)) for c, f in enumerate(layout.cam_free)]
    weak = an.weak + intrinsic_entanglements(S, layout.names, groups, options.intrinsic_ratio)
    return CovarianceResult(cov, sigma2, weak, unobs, S)
