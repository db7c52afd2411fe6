"""``pixart merge``: group blinks into presses by the blink schedule and build board observations.

All cameras share one clock, so a press is found once across cameras:

1. Blink start times of every camera of one input are clustered into LED *events* (a new event
   where consecutive start times are more than ``period_s / 2`` apart).
2. Events are grouped into presses on the schedule: LED ``i`` switches on at ``t0 + i * period_s``.
   Starting at the first unassigned event, every hypothesis "this event is LED k" (k = 0..n-1) is
   tested: all events in the press window must fall on the grid (within ``tol_s``), no event may
   fall between the window and the earliest possible next press (``n * period + lead`` after LED
   1: a press starts after the previous sequence ended), and the press may not start before that
   time after the previous press. Exactly one hypothesis must survive, otherwise the indices are not
   certain and
   the press is rejected (``ambiguous_index``; e.g. no camera saw the first and the last LED).
   Among feasible hypotheses only those that place the most events in this press count: the
   others would need the next press to start at the earliest possible moment with a lone LED.
3. Each blink gets its LED index from its time within the press (never from counting blinks of
   one camera). Per camera: two blinks on one LED index, or a blink off the grid, reject the
   observation; an observation with every LED is complete, one with all but one is kept as partial
   (``complete=false``), fewer LEDs are dropped (counted).
"""

from __future__ import annotations

import logging
import os
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import combinations
from pathlib import PurePath

import numpy as np

from pixart_cli import io, progress
from pixart_cli.errors import InvalidInput
from pixart_cli.models.blinks import BlinkRecord, Blinks
from pixart_cli.models.rig import Rig
from pixart_cli.models.sets import Observation, Press, RejectedPress, Session, Sets

log = logging.getLogger(__name__)

OBSERVATION_REASONS = ("duplicate_led", "off_schedule", "too_few_leds", "unknown_camera",
                       "timing_only_unplaced")
"""Why one camera's view of a press is dropped."""


@dataclass
class Schedule:
    """The blink schedule, s."""

    n: int  # LEDs per press
    lead_s: float
    period_s: float
    tol_s: float  # largest distance of a blink start from its grid time

    def window_s(self) -> float:
        """Time from LED 1 on to the earliest possible LED 1 of the next press."""
        return self.n * self.period_s + self.lead_s


@dataclass
class _Input:
    """One blinks file being merged."""

    session: str
    blinks: list[BlinkRecord]
    starts: np.ndarray  # (n,) blink start times, s (timing-only tracks included)
    usable: np.ndarray  # (n,) bool: index into ``blinks`` (False: timing only)
    cams: np.ndarray  # (n,) camera ids


@dataclass
class _Outcome:
    presses: list[Press] = field(default_factory=list)
    observations: list[Observation] = field(default_factory=list)
    rejected: list[RejectedPress] = field(default_factory=list)
    obs_rejected: Counter[str] = field(default_factory=Counter)


def schedule(rig: Rig, tol_s: float | None = None) -> Schedule:
    """The rig's blink schedule; ``tol_s`` defaults to a quarter of the LED period."""
    b = rig.board.blink
    tol = 0.25 * b.period_s if tol_s is None else tol_s
    if tol <= 0 or tol >= 0.5 * b.period_s:
        raise InvalidInput(f"merge: tolerance {tol} s must be in (0, {0.5 * b.period_s}) "
                           "(half the LED period)")
    return Schedule(len(rig.board.points_m), b.lead_s, b.period_s, tol)


def _events(starts: np.ndarray, usable: np.ndarray,
            sch: Schedule) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cluster sorted start times. Returns (event time (median start) per event, event index per
    start, per event whether it holds a usable blink: events of timing-only tracks are *weak*)."""
    if not len(starts):
        return np.zeros(0), np.zeros(0, np.int64), np.zeros(0, bool)
    new = np.r_[True, np.diff(starts) > 0.5 * sch.period_s]
    ev = np.cumsum(new) - 1
    first = np.nonzero(new)[0]
    times = np.array([float(np.median(g)) for g in np.split(starts, first[1:])])
    strong = np.maximum.reduceat(usable.astype(np.int8), first).astype(bool)
    return times, ev, strong


def _hypotheses(ev: np.ndarray, strong: np.ndarray, i: int, prev_t0: float,
                sch: Schedule) -> list[tuple[float, int, int]]:
    """Feasible (t0, last event index + 1, events on the grid) when event ``i`` is LED k, for each
    k that fits. Weak events (timing only) support a hypothesis when on the grid and are ignored
    otherwise; they never make one infeasible."""
    out = []
    for k in range(sch.n):
        t0 = ev[i] - k * sch.period_s
        if t0 < prev_t0 + sch.window_s() - sch.tol_s:
            continue  # would overlap the previous press
        j = i
        ok = True
        on_grid = 0
        while j < len(ev) and ev[j] <= t0 + (sch.n - 1) * sch.period_s + sch.tol_s:
            off = (ev[j] - t0) / sch.period_s
            if abs(off - round(off)) * sch.period_s <= sch.tol_s:
                on_grid += 1
            elif strong[j]:
                ok = False
                break
            j += 1
        nxt = j
        while nxt < len(ev) and not strong[nxt]:
            nxt += 1
        if ok and nxt < len(ev) and ev[nxt] < t0 + sch.window_s() - sch.tol_s:
            ok = False  # an event after this press's last LED, too early for the next press
        if ok:
            out.append((t0, j, on_grid))
    return out


def _presses_of(inp: _Input, sch: Schedule, rig: Rig, out: _Outcome) -> None:
    """Find the presses of one input and append them, their observations and rejections."""
    order = np.argsort(inp.starts, kind="stable")
    starts = inp.starts[order]
    ev, ev_of, strong = _events(starts, inp.usable[order], sch)
    names = {c.camera_id: c.name for c in rig.cameras}
    i = 0
    prev_t0 = -np.inf
    while i < len(ev):
        hyps = _hypotheses(ev, strong, i, prev_t0, sch)
        if len(hyps) > 1:  # keep those explaining the most events (the others leave orphans)
            most = max(h[2] for h in hyps)
            hyps = [h for h in hyps if h[2] == most]
        if not hyps and not strong[i]:
            out.obs_rejected["timing_only_unplaced"] += 1  # a lone weak event: nothing lost
            i += 1
            continue
        end = hyps[0][1] if hyps else i + 1  # ev_of is sorted: the members are one range
        members = order[np.searchsorted(ev_of, i):np.searchsorted(ev_of, end)]
        cams = sorted({int(c) for c in inp.cams[members]})
        if len(hyps) != 1:
            reason = ("ambiguous_index: the first LED cannot be told (LEDs missing at both ends)"
                      if hyps else "off_schedule: blink times do not fit the LED period")
            out.rejected.append(RejectedPress(session=inp.session, t_s=float(ev[i]),
                                              reason=reason, cameras=cams))
            i = hyps[0][1] if hyps else i + 1
            continue
        t0_guess, j, _ = hyps[0]
        k_ev = np.rint((ev[i:j] - t0_guess) / sch.period_s)
        res = ev[i:j] - k_ev * sch.period_s
        t0 = float(np.median(res[np.abs(res - t0_guess) <= sch.tol_s]))
        prev_t0 = t0
        i = j
        index = len(out.presses)  # numbered across all inputs
        obs = _observations(inp, members, t0, index, sch, names, out.obs_rejected)
        if not obs:
            out.rejected.append(RejectedPress(session=inp.session, t_s=t0, cameras=cams,
                                              reason="too_few_leds: no camera saw enough LEDs"))
            continue
        out.presses.append(Press(press=index, session=inp.session, t_start_s=t0,
                                 cameras=[o.camera_id for o in obs]))
        out.observations.extend(obs)


def _observations(inp: _Input, members: np.ndarray, t0: float, index: int, sch: Schedule,
                  names: dict[int, str], rejected: Counter[str]) -> list[Observation]:
    """One observation per camera of a press from the blinks ``members`` (indices into inp)."""
    per_cam: dict[int, list[int]] = {}
    for m in members.tolist():
        per_cam.setdefault(int(inp.cams[m]), []).append(m)
    obs = []
    for cam in sorted(per_cam):
        if cam not in names:
            rejected["unknown_camera"] += 1
            continue
        slots: dict[int, list[int]] = {}
        weak: set[int] = set()
        off_grid = False
        for m in per_cam[cam]:
            off = (inp.starts[m] - t0) / sch.period_s
            k = int(round(off))
            fits = abs(off - k) * sch.period_s <= sch.tol_s and 0 <= k < sch.n
            if not inp.usable[m]:
                if fits:
                    weak.add(k)  # an LED seen moving: timing only, off-grid ones are ignored
                continue
            if not fits:
                off_grid = True
            slots.setdefault(k, []).append(m)
        if off_grid:
            rejected["off_schedule"] += 1
            log.info("press %d: camera %d: a blink off the schedule, observation dropped", index, cam)
            continue
        if any(len(v) > 1 for v in slots.values()) or weak & set(slots):
            rejected["duplicate_led"] += 1
            log.info("press %d: camera %d: two blinks on one LED, observation dropped", index, cam)
            continue
        points: list[list[float] | None] = [None] * sch.n
        errs: list[float | None] = [None] * sch.n
        for k, (m,) in slots.items():
            b = inp.blinks[m]
            points[k] = [b.u, b.v]
            errs[k] = b.stderr_px
        seen = sum(p is not None for p in points)
        if seen < sch.n - 1:
            rejected["too_few_leds"] += 1
            continue
        obs.append(Observation(press=index, camera_id=cam, camera=names[cam], points=points,
                               stderr_px=errs, complete=seen == sch.n))
    return obs


def _input(b: Blinks) -> _Input:
    timing = b.timing_only
    starts = np.array([x.t_start_s for x in b.blinks] + [x.t_start_s for x in timing], float)
    cams = np.array([x.camera_id for x in b.blinks] + [x.camera_id for x in timing], np.int64)
    usable = np.r_[np.ones(len(b.blinks), bool), np.zeros(len(timing), bool)]
    return _Input(b.session, list(b.blinks), starts, usable, cams)


def summarize(sets: Sets, rig: Rig) -> dict[str, object]:
    """Per camera complete/partial counts, per camera pair shared presses, totals."""
    names = {c.camera_id: c.name for c in rig.cameras}
    per_cam = {names[c]: {"camera_id": c, "complete": 0, "partial": 0} for c in sorted(names)}
    by_press: dict[int, list[int]] = {}
    for o in sets.observations:
        per_cam[names[o.camera_id]]["complete" if o.complete else "partial"] += 1
        by_press.setdefault(o.press, []).append(o.camera_id)
    pairs: Counter[tuple[int, int]] = Counter()
    for cams in by_press.values():
        pairs.update(combinations(sorted(cams), 2))
    pair_table = {f"{names[a]}-{names[b]}": pairs.get((a, b), 0)
                  for a, b in combinations(sorted(names), 2)}
    sessions = Counter(p.session for p in sets.presses)
    return {"presses": len(sets.presses), "observations": len(sets.observations),
            "complete": sum(o.complete for o in sets.observations),
            "partial": sum(not o.complete for o in sets.observations),
            "sessions": dict(sessions), "cameras": per_cam, "pairs": pair_table}


def check_files(paths: Sequence[str], sha256s: Sequence[str | None]) -> None:
    """Refuse a blinks file given twice, before anything is read.

    ``paths``: the files as given (``-`` = stdin); ``sha256s``: their content hashes (None when
    unknown, e.g. a missing file). Two inputs are the same file when their sha256 are equal, when
    both are stdin, or when they are one file (device and inode: links, ``./a`` vs ``a``).
    InvalidInput naming both. A missing file is left to the reader to name.
    """
    seen: dict[tuple[str, object], int] = {}
    for i, (path, sha) in enumerate(zip(paths, sha256s, strict=True)):
        keys: list[tuple[str, object]] = [("sha", sha)] if sha else []
        if path == io.STDIO:
            keys.append(("stdin", None))
        else:
            try:
                st = os.stat(path)
                keys.append(("inode", (st.st_dev, st.st_ino)))
            except OSError:
                pass  # read_model names the missing file
        for key in keys:
            if key in seen:
                first = paths[seen[key]]
                raise InvalidInput(f"{io.display_name(first)} and {io.display_name(path)}: the "
                                   "same blinks file given twice; give each once")
            seen[key] = i


def check_inputs(blinks: list[Blinks], rig: Rig, names: list[str] | None = None) -> None:
    """Refuse inputs that would be counted twice or mixed up, and a rig that fits none of them.

    ``names`` (one per input, for the messages; default ``input 1``, ...). InvalidInput when two
    inputs come from the same capture (equal ``source.sha256`` and file name; equal bytes under
    different names only warn), when two share a session name
    (their presses would be one session), or when no camera of any blink is in the rig. Cameras
    of the blinks that the rig lacks are logged as one warning naming their ids.
    """
    names = names or [f"input {i + 1}" for i in range(len(blinks))]
    by_sha: dict[str, int] = {}
    by_session: dict[str, int] = {}
    for i, b in enumerate(blinks):
        sha = b.source.sha256 if b.source is not None else None
        if sha is not None and sha in by_sha:
            first = blinks[by_sha[sha]].source
            here = b.source.path if b.source else "?"
            there = first.path if first else "?"
            if PurePath(here).name == PurePath(there).name:
                raise InvalidInput(f"{names[by_sha[sha]]} and {names[i]}: both are blinks of the "
                                   f"same capture ({here}, sha256 {sha[:12]}); give each capture "
                                   "once")
            # byte-identical captures under different names: a copy, or synthetic data
            log.warning("%s and %s: their captures %s and %s have the same bytes (sha256 %s): is "
                        "one a copy of the other? Its presses would count twice", names[by_sha[sha]],
                        names[i], there, here, sha[:12])
        if b.session in by_session:
            raise InvalidInput(f"{names[by_session[b.session]]} and {names[i]}: both have session "
                               f"{b.session!r}; re-run `pixart filter --session NAME` on one of "
                               "them so each session has its own name")
        if sha is not None:
            by_sha[sha] = i
        by_session[b.session] = i
    known = {c.camera_id for c in rig.cameras}
    seen = {x.camera_id for b in blinks for x in b.blinks} | {
        x.camera_id for b in blinks for x in b.timing_only}
    unknown = sorted(seen - known)
    if seen and not seen & known:
        raise InvalidInput(f"{', '.join(names)}: none of the blinks' cameras "
                           f"({', '.join(map(str, sorted(seen)))}) is in the rig (camera ids "
                           f"{', '.join(map(str, sorted(known)))}): wrong --rig?")
    if unknown:
        log.warning("%d camera(s) of the blinks are not in the rig, their blinks are dropped: "
                    "camera id %s (rig has %s)", len(unknown), ", ".join(map(str, unknown)),
                    ", ".join(map(str, sorted(known))))


def run(blinks: list[Blinks], rig: Rig, *, tol_s: float | None = None,
        names: list[str] | None = None) -> Sets:
    """Merge blinks files (one per session) into board observations; see the module docstring.

    ``names``: the inputs' file names for messages. Duplicate inputs, duplicate session names and a
    rig without any of the blinks' cameras are InvalidInput (see ``check_inputs``)."""
    check_inputs(blinks, rig, names)
    sch = schedule(rig, tol_s)
    out = _Outcome()
    for b in progress.iterate("merge", blinks, total=len(blinks), unit="sessions"):
        _presses_of(_input(b), sch, rig, out)
    sets = Sets(schema_version="pixart.sets/1", n_points=sch.n,
                presses=out.presses, observations=out.observations, rejected=out.rejected,
                sessions=[Session(name=b.session, mount=b.mount, board_height_m=b.board_height_m)
                          for b in blinks])
    summary = summarize(sets, rig)
    summary["rejected_observations"] = {r: out.obs_rejected[r] for r in OBSERVATION_REASONS
                                        if out.obs_rejected.get(r)}
    summary["rejected_presses"] = dict(Counter(r.reason.split(":")[0] for r in out.rejected))
    sets.summary = summary
    cams = summary.get("cameras")
    for name, c in (cams.items() if isinstance(cams, dict) else ()):
        if not c.get("complete"):
            log.warning("camera %s has no complete observation (all %d LEDs of one press; %d "
                        "partial): the solve cannot place it; drive the board fully into its view",
                        name, sch.n, c.get("partial", 0))
    return sets


def table_lines(sets: Sets) -> list[str]:
    """The summary as text lines: per camera complete/partial, per pair shared presses."""
    s = sets.summary
    lines = ["  camera   complete partial"]
    for name, c in s.get("cameras", {}).items():
        lines.append(f"  {name:8s} {c['complete']:8d} {c['partial']:7d}")
    pairs = s.get("pairs", {})
    if pairs:
        lines.append("  pair                shared presses")
        lines += [f"  {k:19s} {v:6d}" for k, v in pairs.items()]
    return lines
