"""Presses on marked floor points (the rig's ``floor_marks``, ``pixart job --mark``): the job's
``floor_marks`` entries that fix the reference frame's x, y and yaw (docs/plan.md).

A mark names a press by its index in sets.json or by a time within it (the press starting nearest,
within ``MARK_TIME_TOLERANCE_S``); the board point on the mark is the board centre (the mean of the
rig's ``board.points_m``).
"""

from __future__ import annotations

from typing import Any

from pixart_cli.errors import InvalidInput, UsageError
from pixart_cli.models.rig import MARK_TIME_TOLERANCE_S, FloorMark, Rig, check_marks
from pixart_cli.models.sets import Sets

MARK_HELP = ("PRESS:X,Y[,SIGMA]: the board centre of press PRESS (its index in sets.json, or "
             "t=UNIX_S for the press starting nearest that time) sat on the floor point X, Y (m) of "
             "the lab's frame, placed to SIGMA m (default 0.002). Two or more fix the frame's x, y and "
             "yaw; they replace the rig's floor_marks.")


def parse_cli(texts: list[str] | tuple[str, ...]) -> list[FloorMark]:
    """Marks from ``--mark`` texts; UsageError naming the bad one."""
    out: list[FloorMark] = []
    for text in texts:
        press, sep, rest = text.partition(":")
        nums = rest.split(",")
        try:
            if not sep or len(nums) not in (2, 3):
                raise ValueError
            xy = [float(v) for v in nums]
            key: dict[str, Any] = ({"t_s": float(press[2:])} if press.startswith("t=")
                                   else {"press": int(press)})
            mark = FloorMark(**key, x_m=xy[0], y_m=xy[1], **({"sigma_m": xy[2]} if len(xy) == 3 else {}))
        except ValueError:
            raise UsageError(f"--mark {text!r}: expected PRESS:X,Y[,SIGMA] (PRESS an index or t=UNIX_S, "
                             "numbers in m, SIGMA > 0)") from None
        out.append(mark)
    if out:
        try:
            check_marks(out, "--mark")
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    return out


def press_of(mark: FloorMark, sets: Sets, where: str) -> int:
    """The press index a mark names (InvalidInput when the sets have no such press)."""
    if mark.press is not None:
        if not any(p.press == mark.press for p in sets.presses):
            raise InvalidInput(f"{where}: press {mark.press} is not in the sets "
                               f"({len(sets.presses)} presses)")
        return mark.press
    assert mark.t_s is not None
    if not sets.presses:
        raise InvalidInput(f"{where}: t_s {mark.t_s:.3f}: the sets have no press")
    best = min(sets.presses, key=lambda p: abs(p.t_start_s - float(mark.t_s)))  # type: ignore[arg-type]
    if abs(best.t_start_s - mark.t_s) > MARK_TIME_TOLERANCE_S:
        raise InvalidInput(f"{where}: t_s {mark.t_s:.3f}: no press starts within "
                           f"{MARK_TIME_TOLERANCE_S:g} s (nearest: press {best.press} at {best.t_start_s:.3f})")
    return best.press


def job_marks(rig: Rig, sets: Sets, marks: list[FloorMark] | None, seq_for: dict[int, str],
              seen: set[int], complete: set[int] | None = None, floored: bool = True
              ) -> list[dict[str, Any]]:
    """The job's ``floor_marks`` for ``marks`` (None: the rig's). ``seq_for``: press -> board
    sequence; ``seen``: presses with at least one observation; ``complete``: presses the solve
    can place (a complete view in some camera, or partial views in two or more; None: as
    ``seen``); ``floored``: some board sequence has a floor height (the marks fix x, y and yaw
    of a floor frame: without its floor plane the solve's frame gate rejects the result)."""
    where = "--mark" if marks is not None else "rig: floor_marks"
    chosen = rig.floor_marks if marks is None else marks
    if not chosen:
        return []
    if not floored:
        raise InvalidInput(f"{where}: marked floor points fix x, y and yaw of a floor frame, but no board "
                           "pose of the job is on the floor: add --floor (every press flat at the rig's "
                           "board.height_m) or a floor session (pixart filter --mount floor)")
    full = seen if complete is None else complete
    pts = rig.board.points_m
    centre = [sum(p[a] for p in pts) / len(pts) for a in range(3)]
    out: list[dict[str, Any]] = []
    used: dict[int, int] = {}
    for i, m in enumerate(chosen):
        k = press_of(m, sets, f"{where}[{i}]")
        if k in used:
            raise InvalidInput(f"{where}[{i}]: {m.label()} is press {k}, marked already by "
                               f"{where}[{used[k]}]")
        used[k] = i
        if k not in seen:
            raise InvalidInput(f"{where}[{i}]: press {k} has no board observation, so it cannot mark the floor")
        if k not in full:
            raise InvalidInput(f"{where}[{i}]: press {k} has no complete view (all {len(pts)} LEDs) in any "
                               "camera nor partial views in two, so the solve cannot place it on its mark: "
                               "mark a press a camera saw whole")
        out.append({"sequence": seq_for[k], "index": k, "point_m": centre, "x_m": m.x_m, "y_m": m.y_m,
                    "sigma_m": m.sigma_m})
    return out
