"""Issue 5's acceptance: simulator -> capture replay -> filter -> merge, scored against the truth.

Simulated with sunlight, single-sample jumps (1 %), lost frames (1 %), moving-board starts (10 %
of presses; their first LED moves 3 px per sample and must be rejected, so those observations are
partial and not counted as "truly complete"). The criteria are the issue's: >= 99 % of truly
complete observations recovered, no wrong LED index, no false observation, >= 97 % of points
within 3 standard errors of the true projection per coordinate, all within 1 px."""

from __future__ import annotations

from pathlib import Path

import pytest

from pixart_cli.capture import stage as capture
from pixart_cli.filter import stage
from pixart_cli.merge import stage as merge
from pixart_cli.simulate import stage as simulate
from tests.truth_eval import score

CASES = [
    ("ceiling16", 60, 3, {"lost_rate": 0.01, "glitch_rate": 0.01}),
    ("ceiling4", 60, 21, {"lost_rate": 0.01, "stuck_camera": 2}),
    # low noise: integer rounding is no longer dithered, its bias must be in the standard error
    ("ceiling4", 40, 32, {"noise_px": 0.15}),
]


@pytest.mark.slow
@pytest.mark.parametrize(("preset", "presses", "seed", "faults"), CASES)
def test_against_simulator_truth(tmp_path: Path, preset: str, presses: int, seed: int,
                                 faults: dict) -> None:
    rig = simulate.preset(preset)
    truth = simulate.run(rig, tmp_path, presses=presses, seed=seed, sun=True, **faults)
    capture.replay(str(tmp_path / "capture.log"), rig, str(tmp_path / "raw.json"))
    blinks = stage.run(str(tmp_path / "raw.json"), rig)
    assert blinks.rejected.get("long", 0) >= 1  # the sun blob
    assert blinks.rejected.get("jump", 0) > 0 and blinks.rejected.get("drift", 0) > 0
    assert len(blinks.timing_only) >= blinks.rejected["drift"]
    if "stuck_camera" in faults:
        stuck = [c.camera_id for c in blinks.cameras if c.stuck_axis]
        assert stuck == [rig.cameras[faults["stuck_camera"]].camera_id]
    sets = merge.run([blinks], rig)
    s = score(truth, sets)
    assert s.truly_complete >= 40
    assert s.recall >= 0.99, s.missed
    assert s.wrong_index == 0 and s.false_observations == 0
    assert s.frac_3se >= 0.97
    assert s.worst_px <= 1.0
