"""Score merge output against the simulator's truth (used by the filter/merge acceptance tests)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pixart_cli.models.sets import Sets
from pixart_cli.models.truth import Truth


@dataclass
class Score:
    """What the acceptance criteria of issue 5 look at."""

    truly_complete: int = 0
    recovered_complete: int = 0
    wrong_index: int = 0
    false_observations: int = 0
    points: int = 0
    within_3se: int = 0
    within_1px: int = 0
    z: list[float] = field(default_factory=list)   # (point - true projection) / stderr, per coordinate
    worst_px: float = 0.0
    missed: list[tuple[int, int]] = field(default_factory=list)

    @property
    def recall(self) -> float:
        return self.recovered_complete / max(self.truly_complete, 1)

    @property
    def frac_3se(self) -> float:
        return self.within_3se / max(self.points, 1)


def score(truth: Truth, sets: Sets, min_samples: int = 5, match_s: float = 0.05) -> Score:
    """Match presses by LED 1 on-time, observations by (press, camera); compare points to truth.

    Truly complete: a still press (no moving start) whose sighting has all LEDs in view, each
    logged in at least ``min_samples`` samples, by a camera without a stuck axis. A point is given the wrong index when it is closer
    to another LED's true projection than to its own."""
    s = Score()
    stuck = {f.camera_id for f in truth.faults if f.kind == "stuck_axis"}
    on = np.array([p.led_on_s[0] for p in truth.presses])
    by_key = {(o.press, o.camera_id): o for o in sets.observations}
    press_of = {}
    for pr in sets.presses:
        k = int(np.argmin(np.abs(on - pr.t_start_s)))
        press_of[pr.press] = k if abs(on[k] - pr.t_start_s) < match_s else None
    truth_of = {v: k for k, v in press_of.items() if v is not None}
    for tp in truth.presses:
        for sg in tp.sightings:
            if (not tp.moving_start and sg.camera_id not in stuck and all(uv is not None for uv in sg.uv)
                    and min(sg.samples) >= min_samples):
                s.truly_complete += 1
                o = by_key.get((truth_of.get(tp.index, -1), sg.camera_id))
                if o is not None and o.complete:
                    s.recovered_complete += 1
                else:
                    s.missed.append((tp.index, sg.camera_id))
    for o in sets.observations:
        k = press_of.get(o.press)
        sight = None if k is None else next(
            (g for g in truth.presses[k].sightings if g.camera_id == o.camera_id), None)
        if sight is None:
            s.false_observations += 1
            continue
        for i, (pt, se) in enumerate(zip(o.points, o.stderr_px, strict=True)):
            if pt is None:
                continue
            true = sight.uv[i]
            if true is None:
                s.false_observations += 1
                continue
            d = float(np.hypot(pt[0] - true[0], pt[1] - true[1]))
            others = [float(np.hypot(pt[0] - uv[0], pt[1] - uv[1])) for j, uv in enumerate(sight.uv)
                      if j != i and uv is not None]
            if others and min(others) < d:
                s.wrong_index += 1
            s.points += 1
            s.within_3se += abs(pt[0] - true[0]) <= 3 * se and abs(pt[1] - true[1]) <= 3 * se
            s.z.extend(((pt[0] - true[0]) / se, (pt[1] - true[1]) / se))
            s.within_1px += d <= 1.0
            s.worst_px = max(s.worst_px, d)
    return s


def main(argv: list[str]) -> int:
    """``python -m tests.truth_eval OUT_DIR PRESET PRESSES SEED [option=value ...]``: simulate (with
    sun), replay, filter, merge and print the score (the figures in docs/filter_merge.md)."""
    import ast
    from pathlib import Path

    from pixart_cli import io
    from pixart_cli.capture import stage as capture
    from pixart_cli.filter import stage as filter_stage
    from pixart_cli.merge import stage as merge
    from pixart_cli.simulate import stage as simulate

    out, preset, presses, seed = Path(argv[0]), argv[1], int(argv[2]), int(argv[3])
    faults = {k: ast.literal_eval(v) for k, v in (a.split("=", 1) for a in argv[4:])}
    rig = simulate.preset(preset)
    truth = simulate.run(rig, out, presses=presses, seed=seed, sun=True, **faults)
    capture.replay(str(out / "capture.log"), rig, str(out / "raw.json"))
    blinks = filter_stage.run(str(out / "raw.json"), rig)
    sets = merge.run([blinks], rig)
    io.write_model(out / "blinks.json", blinks)
    io.write_model(out / "sets.json", sets)
    s = score(truth, sets)
    print(f"{preset} presses={presses} seed={seed} {faults}: recovered {s.recovered_complete}/"
          f"{s.truly_complete} ({s.recall:.2%}), wrong index {s.wrong_index}, false "
          f"{s.false_observations}, within 3 se {s.frac_3se:.2%}, within 1 px "
          f"{s.within_1px / max(s.points, 1):.2%}, worst {s.worst_px:.2f} px; rejected "
          f"{blinks.rejected}")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv[1:]))
