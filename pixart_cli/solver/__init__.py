"""Numerical solver core: Levenberg-Marquardt with analytic Jacobians and a Schur complement over
sequence poses (docs/solver.md, docs/solver_interface.md).

The package itself is light (no numpy until a name below is used), so the CLI can offer
:data:`LOSSES` as choices without importing the numeric core.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from pixart_cli.solver.losses import LOSSES

if TYPE_CHECKING:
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

_FROM_PROBLEM = ("CameraVar", "Link", "ObsBlock", "PoseVar", "Problem", "SequenceVar", "Solution",
                 "SolveOptions", "WeakDirection")


def __getattr__(name: str) -> Any:
    if name in _FROM_PROBLEM:
        return getattr(importlib.import_module("pixart_cli.solver.problem"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def solve(problem: Problem, options: SolveOptions | None = None) -> Solution:
    """Solve ``problem`` (see :mod:`pixart_cli.solver.lm`)."""
    from pixart_cli.solver.lm import solve as _solve
    return _solve(problem, options)


__all__ = [
    "LOSSES", "CameraVar", "Link", "ObsBlock", "PoseVar", "Problem", "SequenceVar", "Solution",
    "SolveOptions", "WeakDirection", "solve",
]
