"""The plan's floor picture: the predicted single-camera sigma after the plan over the seen floor
(worst height), the cameras, the numbered presses (circles: floor, triangles: hand-held) and the
presses already made (grey crosses, with ``--sets``)."""

from __future__ import annotations

import io as _io

import numpy as np

from pixart_cli.models.plan import Plan


def png(plan: Plan, state: object) -> bytes:
    """The picture as PNG bytes (matplotlib's Agg canvas, no display)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from pixart_cli.plan.stage import PlanState
    from pixart_cli.plan.targets import sigmas

    assert isinstance(state, PlanState)
    after = sigmas(state.rows, state.C)
    k = int(np.argmax([np.percentile(s, 95) if len(s) else -1 for s in after]))
    xy, _ = state.rows[k]
    fig = Figure(figsize=(7.5, 6.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    # one value per grid point: the worst camera that sees it
    keys = np.round(xy, 4)
    uniq, inv = np.unique(keys, axis=0, return_inverse=True)
    worst = np.zeros(len(uniq))
    np.maximum.at(worst, inv.ravel(), after[k])
    sc = ax.scatter(uniq[:, 0], uniq[:, 1], c=worst, s=18, marker="s", cmap="viridis")
    fig.colorbar(sc, ax=ax, label=f"sigma after the plan at {state.heights[k]:g} m, mm (worst camera)")
    for c in state.cams:
        ax.plot(c.T[0, 3], c.T[1, 3], "k+", ms=10)
        ax.annotate(c.name, (c.T[0, 3], c.T[1, 3]), fontsize=7, xytext=(3, 3), textcoords="offset points")
    if state.made is not None and len(state.made.T):
        ax.plot(state.made.xyz[:, 0], state.made.xyz[:, 1], "x", color="0.5", ms=5,
                label=f"{len(state.made.T)} presses made (--sets)")
        ax.legend(loc="upper right", fontsize=7)
    for p in plan.presses:
        ax.plot(p.x_m, p.y_m, "o" if p.mount == "floor" else "^", color="tab:red", ms=9, mfc="none")
        ax.annotate(str(p.index + 1), (p.x_m, p.y_m), fontsize=7, color="tab:red", ha="center", va="center")
    ax.set(xlabel="x, m (floor frame)", ylabel="y, m", aspect="equal",
           title=f"plan: {len(plan.presses)} presses, predicted p95 {plan.predicted.before_mm:.3g} -> "
                 f"{plan.predicted.after_mm:.3g} mm")
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return buf.getvalue()
