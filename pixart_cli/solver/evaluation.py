"""One evaluation of the problem at a state: residuals and Jacobians of every block, the priors,
the robust cost, and the IRLS point weights derived from them.

Both the iteration (:mod:`pixart_cli.solver.lm`) and the covariance
(:mod:`pixart_cli.solver.covariance`) use these, so they live below both (no import circle).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from pixart_cli.solver import robust
from pixart_cli.solver.layout import Layout, State
from pixart_cli.solver.problem import Problem
from pixart_cli.solver.residuals import BlockEval, PriorEval, evaluate_blocks, evaluate_priors

log = logging.getLogger(__name__)


@dataclass
class Evaluation:
    """Everything known at one state: block and prior evaluations, robust cost and the number of
    valid active points."""

    st: State
    blocks: list[BlockEval]
    prior: PriorEval
    cost: float
    n_valid: int
    groups: list[BlockEval] | None = None   # the same, stacked per layout.groups


def evaluate(layout: Layout, st: State, active: list[np.ndarray], jac: bool = True) -> Evaluation:
    """Evaluate every block and the priors at ``st``; only ``active`` points (per block (M,)
    bool) count in the cost."""
    p = layout.problem
    blocks, groups = evaluate_blocks(layout, st, jac)
    prior = evaluate_priors(layout, st, jac)
    cost = 0.5 * float(prior.r @ prior.r)
    n_valid = 0
    for g, e in zip(layout.groups, groups, strict=True):     # per group: one pass over its points
        m = e.valid & np.concatenate([active[b] for b in g.blocks])
        z = np.einsum("mi,mi->m", e.r, e.r)[m]
        cost += 0.5 * float(np.sum(robust.rho(p.loss, z, p.loss_scale)))
        n_valid += int(m.sum())
    return Evaluation(st, blocks, prior, cost, n_valid, groups)


def point_weights(problem: Problem, ev: Evaluation, active: list[np.ndarray]) -> list[np.ndarray]:
    """IRLS weight per point (M,) per block, 0 for inactive (outlier/unused) or invalid points."""
    out = []
    if problem.loss == "linear":               # rho'(z) = 1: no need for the squared residuals
        return [(e.valid & a).astype(float) for e, a in zip(ev.blocks, active, strict=True)]
    for e, a in zip(ev.blocks, active, strict=True):
        z = np.einsum("mi,mi->m", e.r, e.r)
        w = robust.weight(problem.loss, z, problem.loss_scale)
        out.append(np.where(e.valid & a, w, 0.0))
    return out
