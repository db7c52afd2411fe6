"""Numerical solver core: Levenberg-Marquardt with analytic Jacobians and a Schur complement over
sequence poses (docs/solver.md, docs/solver_interface.md)."""

from __future__ import annotations

from pixart_cli.solver.problem import (
    CameraVar,
    Link,
    ObsBlock,
    PoseVar,
    Problem,
    SequenceVar,
    Solution,
    SolveOptions,
    WeakDirection,
)


def solve(problem: Problem, options: SolveOptions | None = None) -> Solution:
    """Solve ``problem`` (see :mod:`pixart_cli.solver.lm`)."""
    from pixart_cli.solver.lm import solve as _solve
    return _solve(problem, options)


__all__ = [
    "CameraVar", "Link", "ObsBlock", "PoseVar", "Problem", "SequenceVar", "Solution",
    "SolveOptions", "WeakDirection", "solve",
]
