"""Does the plan's own prediction hold (issue 14: within 1.5x)? Simulated ceiling4 labs (the
simulator's truth cameras and LED model, 0.1 px): a baseline of 30 flat presses, a 40-press plan
from its result.json, then the baseline plus the first 10, 20 and 40 planned presses placed in the
lab (by the x, y, yaw the cameras' floor localisation has against the truth), solved by the default
job + solve, scored by the true single-camera localisation p95 of held-out LEDs over the floor at
0.15, 0.45 and 0.9 m after aligning x, y and yaw only, against the plan's predicted p95 after k
presses.

One lab's p95 is one draw of errors correlated over the whole floor: a Monte Carlo of the solved
covariance puts its 5-95 % range at about 0.65-1.6x its median (docs/plan.md), so 1.5x per seed
is near the edge of chance; the geometric mean over seeds and presses must be within 1.25x."""

from __future__ import annotations

import numpy as np
import pytest

from bench import bench_plan as bp

SEEDS = (1, 2, 3, 4)
KS = [10, 20, 40]


@pytest.mark.slow
def test_plan_prediction_holds_within_1_5x() -> None:
    ratios = []
    for seed in SEEDS:
        for k, measured, predicted in bp.prediction(seed, KS):
            print(f"seed {seed} k {k}: measured {measured:.3f} mm, predicted {predicted:.3f} mm, "
                  f"ratio {measured / predicted:.2f}")
            ratios.append(measured / predicted)
    r = np.asarray(ratios)
    assert np.all((r > 1 / 1.5) & (r < 1.5)), r
    assert 0.8 < float(np.exp(np.mean(np.log(r)))) < 1.25
