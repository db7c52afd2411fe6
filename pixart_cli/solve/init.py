"""Initial values without good guesses (docs/job_solve.md, "Initialisation").

1. Per observation (block, frame) the board pose in the camera from PnP on the points undistorted by
   the camera model's ``unproject`` (normalised coordinates, identity K): IPPE
   (:func:`pixart_cli.pnp.ippe`, equal to ``cv2.solvePnPGeneric`` with ``SOLVEPNP_IPPE``) gives the
   two mirror solutions of a small planar board; both are kept. Every view of the job with the
   same number of points is one stack (:mod:`.candidates`).
2. Per sequence, the overlap graph of the blocks (an edge = frames seen by both) is split into
   components; more than one component that is not held by constant transforms is an error naming
   the cameras of each component. A maximum spanning tree (weights = shared frames) gives each block's
   chain head ``A`` (the product of the links before the sequence) relative to the root, from the
   consensus of the 2x2 mirror combinations over the shared frames.
3. The tree is placed in the reference frame: through constant transforms when the root has them,
   else by the mean offset to the transforms with a value (the rig's pose guesses).
4. Each frame's sequence pose is the candidate (over cameras and mirror solutions) with the smallest
   reprojection error over every camera that saw it.
5. Cameras the tree could not place (only partial views, or a component linked to the others only
   by partial views) are placed by resection from the board points of the initialised frames;
   frames seen only partially (3 LEDs) by two or more cameras get a pose from P3P, refined over all
   their views (:func:`pixart_cli.solve.partial.partial_frames`).

Chains: ``X_cam = A S B X_board`` with ``A``, ``B`` products of global transforms (or inverses).
"""

from __future__ import annotations

import heapq
import logging
from collections import defaultdict
from collections.abc import Callable, Sequence
from typing import overload

import numpy as np

from pixart_cli import geometry
from pixart_cli.errors import SolveFailed
from pixart_cli.solve import consensus as consensus_mod
from pixart_cli.solve.batch import FrameViews, run_rows
from pixart_cli.solve.candidates import (
    CandStack,
    edge_candidates,
    observation_candidates,
    stack_of,
)
from pixart_cli.solve.chains import Link, chain_values, compose_links, flatten_pose, split_chain
from pixart_cli.solve.consensus import consensus_stack, mean_transform, rot_angle
from pixart_cli.solve.jobio import ParsedJob
from pixart_cli.solve.partial import partial_frames, resect_unplaced, score_frames

log = logging.getLogger(__name__)




def _components(nodes: list[int], weight: dict[tuple[int, int], int]) -> list[list[int]]:
    parent = {n: n for n in nodes}

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for (a, b), w in weight.items():
        if w > 0:
            parent[find(a)] = find(b)
    groups: dict[int, list[int]] = defaultdict(list)
    for n in nodes:
        groups[find(n)].append(n)
    return sorted(groups.values(), key=lambda g: (-len(g), g))


Start = tuple[str, dict[str, np.ndarray], dict[str, dict[int, np.ndarray]]]


class Starts(Sequence[Start]):
    """The starts of :func:`starts`, best (smallest score) first. A start whose score without its
    partial-view frames (a lower bound: those frames only add to it) already exceeds every
    complete start's is finished (:func:`partial_frames`, score) only when a caller reaches it;
    the order is the same as if every start had been finished at once."""

    def __init__(self, ready: list[tuple[float, Start]],
                 pending: list[Callable[[], tuple[float, Start]]]) -> None:
        self._ready = [s for _, s in sorted(ready, key=lambda x: x[0])]
        self._pending = pending

    def _finish(self) -> None:
        if self._pending:
            done = sorted((f() for f in self._pending), key=lambda x: x[0])
            self._pending = []
            self._ready += [s for _, s in done]

    def __len__(self) -> int:
        return len(self._ready) + len(self._pending)

    @overload
    def __getitem__(self, i: int) -> Start: ...

    @overload
    def __getitem__(self, i: slice) -> list[Start]: ...

    def __getitem__(self, i: int | slice) -> Start | list[Start]:
        if isinstance(i, slice) or not 0 <= i < len(self._ready):
            self._finish()
        return self._ready[i]


def initialise(pj: ParsedJob, values: list[np.ndarray]) -> tuple[dict[str, np.ndarray],
                                                                   dict[str, dict[int, np.ndarray]]]:
    """Initial pose T per global transformation and per sequence {frame: T} (the best start).
    Raises SolveFailed for a disconnected camera-overlap graph."""
    _, poses, seq_T = starts(pj, values)[0]
    return poses, seq_T


def starts(pj: ParsedJob, values: list[np.ndarray]) -> Starts:
    """The initial values to try, best first: ``("spanning tree", ...)`` from the data, and, when
    every transform of the chains has a value (the rig's guesses), ``("pose values", ...)``; ordered
    by their capped reprojection score (few or noisy shared views can mislead the tree). A start
    that cannot come first is finished only when reached (:class:`Starts`): its score without its
    partial-view frames already exceeds every complete start's, or (the rig's guesses) before its
    refinement rounds it scores more than REFINE_DEFER times them."""
    ext = [np.ptp(b.X, axis=0).max() for b in pj.blocks if len(b.X)]
    consensus_mod.set_scale_hint(float(np.median(ext)) if ext else 1.0)
    cands = observation_candidates(pj, values)
    hard = {n for n, p in pj.poses.items() if p.constant}
    ready: list[tuple[float, Start]] = []
    pending: list[Callable[[], tuple[float, Start]]] = []

    def add(label: str, use_data: bool, seq_values: bool = False) -> None:
        best = max((sc for sc, _ in ready), default=None)
        if best is not None and not use_data and not seq_values:
            pre = _unrefined_score(pj, values, cands)
            if pre > REFINE_DEFER * best:
                log.debug("initial reprojection score: %s %.4g before its refinement (above %g x "
                          "%.4g): refined when tried", label, pre, REFINE_DEFER, best)

                def later() -> tuple[float, Start]:
                    T, seq, score, _ = _initialise_with(pj, values, cands, hard, use_data=False)
                    log.debug("initial reprojection score: %s %.4g", label, score)
                    return score, (label, T, seq)

                pending.append(later)
                return
        T, seq, score, finish = _initialise_with(pj, values, cands, hard, use_data=use_data,
                                                 seq_values=seq_values, defer_above=best)
        if finish is None:
            log.debug("initial reprojection score: %s %.4g", label, score)
            ready.append((score, (label, T, seq)))
            return
        log.debug("initial reprojection score: %s >= %.4g without its partial-view frames "
                  "(above %.4g): finished when tried", label, score, best)

        def done(finish: Callable[[], tuple[dict[str, dict[int, np.ndarray]], float]] = finish,
                 T: dict[str, np.ndarray] = T) -> tuple[float, Start]:
            seq_T, total = finish()
            log.debug("initial reprojection score: %s %.4g", label, total)
            return total, (label, T, seq_T)

        pending.append(done)

    add("spanning tree", use_data=True)
    valued = all(pj.poses[name].T is not None for b in pj.blocks for name, is_seq, _ in b.chain
                 if not is_seq)
    if valued and any(p.prior_T is not None for p in pj.poses.values()):
        add("pose values", use_data=False)
    seqs_used = {b.seq for b in pj.blocks}
    if valued and seqs_used and all(pj.seqs[s].prior and pj.seqs[s].values for s in seqs_used):
        # a solved job (pixart export --format visgeom): start where the earlier solve ended
        add("job values", use_data=False, seq_values=True)
    return Starts(ready, pending)


REFINE_DEFER = 100.0   # a start scoring this many times the complete ones before refinement waits
PRESCORE_FRAMES = 256    # ... scored on about this many of its frames (every k-th), scaled up


def _pose_values(pj: ParsedJob) -> dict[str, np.ndarray | None]:
    """A copy of every transform's value in the job (None where it has none)."""
    return {n: (None if p.T is None else p.T.copy()) for n, p in pj.poses.items()}


def _frame_sample(ids: np.ndarray) -> np.ndarray:
    """Every k-th of the frame ids, about PRESCORE_FRAMES of them (all when there are fewer)."""
    return ids[::max(1, len(ids) // PRESCORE_FRAMES)]


def _unrefined_score(pj: ParsedJob, values: list[np.ndarray], cands: list[dict[int, list[np.ndarray]]]) -> float:
    """The capped reprojection score of the frames the transforms' own values give (no refinement
    rounds, no partial views), estimated from every k-th frame (PRESCORE_FRAMES of them): what
    refinement starts from. On 10 jobs (the samples, lab and hall
    rigs, the 16-camera grid) the rig's guesses scored 27-253 times the spanning tree before
    refinement, and refinement lowered that by up to 17x (a lab night: 42x to 2.4x), hence
    REFINE_DEFER's margin."""
    T = _pose_values(pj)
    total = 0.0
    for seq in pj.seqs:
        blocks = [i for i, b in enumerate(pj.blocks) if b.seq == seq and cands[i]]
        if not blocks:
            continue
        ids = np.unique(np.concatenate([stack_of(cands[i]).frames for i in blocks]))
        sub = _frame_sample(ids)   # an estimate is enough against REFINE_DEFER
        total += _init_frames(pj, seq, blocks, cands, values, T, frames=sub,
                              score_only=True)[1] * len(ids) / len(sub)
    return total


def _initialise_with(pj: ParsedJob, values: list[np.ndarray], cands: list[dict[int, list[np.ndarray]]],
                     hard: set[str], use_data: bool, seq_values: bool = False,
                     defer_above: float | None = None
                     ) -> tuple[dict[str, np.ndarray], dict[str, dict[int, np.ndarray]], float,
                                Callable[[], tuple[dict[str, dict[int, np.ndarray]], float]] | None]:
    """One start. ``use_data``: place the cameras by the spanning tree (else keep the transforms'
    values); ``seq_values``: frames with a value in the job start from it (a solved job). Frames no
    camera saw with 4 or more points are initialised from their partial views (:func:`partial_frames`).
    Returns (poses, sequence frames, capped reprojection score over every initialised frame, None);
    with ``defer_above``, when the score of the frames before the partial views already exceeds it:
    (poses, those frames, that score, a function giving the finished frames and score later)."""
    T = _pose_values(pj)
    assigned: set[str] = set(hard) if use_data else set(T)
    full: list[tuple[str, dict[str, np.ndarray | None], dict[int, np.ndarray], float | None]] = []
    for seq in pj.seqs:
        blocks = [i for i, b in enumerate(pj.blocks) if b.seq == seq and cands[i]]
        placed = {pj.blocks[i].camera for i in blocks}   # a camera's absent-LED blocks need no views
        for k in sorted({b.camera for b in pj.blocks if b.seq == seq} - placed) if use_data else []:
            where = ", ".join(f"data[{b.index}]" for b in pj.blocks if b.seq == seq and b.camera == k)
            log.warning("camera %s: no view with 4 or more points in %s: it cannot be placed",
                        pj.cams[k].name, where)
        if not blocks:
            continue
        detached, msg = _init_sequence(pj, seq, blocks, cands, T, hard, assigned, place=use_data)
        every = blocks
        blocks = [i for i in blocks if i not in detached]
        known: float | None = None
        if seq_values:
            frames, _ = _init_frames(pj, seq, blocks, cands, values, T)
            observed = {int(f) for b in pj.blocks if b.seq == seq for f in b.frame}
            frames.update({f: S for f, S in pj.seqs[seq].values.items() if f in observed})
        else:
            frames, known = _refine(pj, seq, blocks, cands, values, T, hard)
        if use_data:
            resect_unplaced(pj, seq, values, T, assigned, frames)
        if detached:
            if any(split_chain(pj.blocks[i].chain)[0][0][0] not in assigned for i in detached):
                raise SolveFailed(msg)
            more, _ = _init_frames(pj, seq, every, cands, values, T)   # the detached cameras' own views
            frames = {**more, **frames}
            known = None
        # checked after the resection, which sets only heads not yet assigned: the tree assigned
        # every head link of ``blocks``, and a camera it places has no candidates (its block is
        # not in ``blocks``: _same_views fails)
        if known is not None and not _same_views(pj, seq, blocks, T):
            known = None
        full.append((seq, {n: (None if t is None else t.copy()) for n, t in T.items()}, frames, known))
    poses = {n: (t if t is not None else np.eye(4)) for n, t in T.items()}
    vals = [np.array(v, dtype=float, copy=True) for v in values]

    def finish() -> tuple[dict[str, dict[int, np.ndarray]], float]:
        """Each sequence's frames plus those from partial views, and the summed score (the
        transforms as they were when the sequence was initialised)."""
        seq_T: dict[str, dict[int, np.ndarray]] = {}
        total = 0.0
        for seq, Ts, frames, known in full:
            seq_T[seq], score = partial_frames(pj, seq, vals, Ts, frames, full_score=known)
            total += score
        return seq_T, total

    if defer_above is not None:
        bound = sum(score_frames(pj, seq, vals, Ts, frames) if known is None else known
                    for seq, Ts, frames, known in full)
        if bound > defer_above:
            return poses, {seq: frames for seq, _, frames, _ in full}, bound, finish
    seq_T, total = finish()
    return poses, seq_T, total, None


def _same_views(pj: ParsedJob, seq: str, blocks: list[int], T: dict[str, np.ndarray | None]) -> bool:
    """Whether the frames' score over ``blocks`` (unknown chain values as the identity, the
    refinement's) is their score over every block of ``seq`` with values (:func:`score_frames`):
    the same blocks, every one of them with values, and ``seq`` not constant."""
    if pj.seqs[seq].constant:
        return False
    seen = [i for i, b in enumerate(pj.blocks) if b.seq == seq and len(b.frame)]
    if seen != sorted(blocks):
        return False
    return all(A is not None and B is not None
               for A, B in (chain_values(pj.blocks[i].chain, T) for i in seen))


REFINE_ROUNDS = 3


def _refine(pj: ParsedJob, seq: str, blocks: list[int], cands: list[dict[int, list[np.ndarray]]],
            values: list[np.ndarray], T: dict[str, np.ndarray | None], hard: set[str]
            ) -> tuple[dict[int, np.ndarray], float]:
    """Alternate: frames from the cameras, then each camera (a chain head of one free transform)
    from the frames it saw (its mirror candidate nearest the current frame pose, chordal mean); a
    round is kept when it lowers the score. On a job of more than 2 PRESCORE_FRAMES frames a round
    is first scored on every k-th frame (PRESCORE_FRAMES of them) and all frames are scored only
    when those improve (the spanning tree's first round made 5 of 11 jobs worse: on the 2,000-press
    grid the full scoring it skips is ~20 ms). The views' rows are gathered once; a round only
    moves their heads (:meth:`FrameViews.with_heads`). Returns the frames and their score over
    ``blocks`` (what :func:`_initialise_with` reuses when those are all the views, :func:`_same_views`)."""
    fv = FrameViews(pj, seq, values, T, blocks=blocks, identity_missing=True)   # rows built once
    frames, score, best = _init_frames_scored(pj, seq, blocks, cands, values, T, views=fv)
    ids = np.asarray(sorted(frames), dtype=np.int64)
    sub = _frame_sample(ids) if len(ids) > 2 * PRESCORE_FRAMES else None
    sub_score = 0.0 if sub is None else _part_score(best, sub)   # those frames' share, not rescored
    for _ in range(REFINE_ROUNDS):
        saved = {n: (None if t is None else t.copy()) for n, t in T.items()}
        moved = False
        fids = np.fromiter(frames, dtype=np.int64, count=len(frames))
        at = np.argsort(fids)
        fids = fids[at]
        S_inv = geometry.invert(np.asarray(list(frames.values())).reshape(-1, 4, 4)[at])
        for i in blocks:
            head, tail = split_chain(pj.blocks[i].chain)
            if len(head) != 1 or head[0][0] in hard or T.get(head[0][0]) is None:
                continue
            name, _, direct = head[0]
            Bi = compose_links(tail, T)
            Bi = np.eye(4) if Bi is None else Bi
            Tn = T[name]
            assert Tn is not None
            A = Tn if direct else geometry.invert(Tn)
            implied = _implied_heads(stack_of(cands[i]), fids, S_inv, A, Bi)
            if len(implied) >= 2:
                A_new = mean_transform(implied)
                T[name] = A_new if direct else geometry.invert(A_new)
                moved = True
        if not moved:
            break
        moved_fv = fv.with_heads(T)
        if sub is not None:
            new_sub = _init_frames(pj, seq, blocks, cands, values, T, frames=sub, views=moved_fv,
                                   score_only=True)[1]
            if new_sub >= sub_score:
                T.update(saved)   # no better on the sample: keep the previous cameras
                break
            sub_score = new_sub
        new_frames, new_score = _init_frames(pj, seq, blocks, cands, values, T, views=moved_fv)
        if new_score >= score:
            T.update(saved)   # no better: keep the previous cameras
            break
        frames, score, fv = new_frames, new_score, moved_fv
    return frames, score


def _implied_heads(st: CandStack, fids: np.ndarray, S_inv: np.ndarray, A: np.ndarray,
                   B: np.ndarray) -> np.ndarray:
    """Per frame of the block's candidates ``st`` that has a pose (``fids``, sorted, the inverse
    poses ``S_inv``), the chain head its candidate nearest in rotation to ``A`` implies
    (``C B^-1 S^-1``; the first candidate on ties), all frames at once: (n, 4, 4)."""
    at = np.minimum(np.searchsorted(fids, st.frames), max(len(fids) - 1, 0))
    has = fids[at] == st.frames if len(fids) else np.zeros(len(st.frames), dtype=bool)
    if not has.any():
        return np.zeros((0, 4, 4))
    ct = st.count[has]
    g = np.repeat(np.arange(len(ct)), ct)
    opts = st.C[run_rows(st.start[has], ct)] @ geometry.invert(B) @ S_inv[at[has]][g]
    d = rot_angle(A[:3, :3], opts[:, :3, :3])
    order = np.lexsort((d, g))
    first = np.r_[True, g[order][1:] != g[order][:-1]]
    return opts[order[first]]


def _is_hard(links: list[Link], hard: set[str]) -> bool:
    return all(name in hard for name, _, _ in links)


def _init_sequence(pj: ParsedJob, seq: str, blocks: list[int], cands: list[dict[int, list[np.ndarray]]],
                   T: dict[str, np.ndarray | None], hard: set[str], assigned: set[str],
                   place: bool = True) -> tuple[list[int], str]:
    """Check the overlap graph and (``place``) place its components. Returns the blocks detached
    from it and the error to raise if they cannot be placed otherwise: when placing, the blocks of
    the extra components not held by constant transforms whose chain head is one free transform
    are detached (their cameras may still be placed from partial views, :func:`_resect_unplaced`);
    any other disconnected graph raises SolveFailed naming the components."""
    heads = {i: split_chain(pj.blocks[i].chain) for i in blocks}
    weight: dict[tuple[int, int], int] = {}
    for a_i, a in enumerate(blocks):
        for b in blocks[a_i + 1:]:
            weight[(a, b)] = len(cands[a].keys() & cands[b].keys())
    comps = _components(blocks, weight)
    # a component whose cameras are all placed already (constant, an earlier sequence, the pose
    # values) needs no overlap with the others: a floor and a hand session share the cameras
    soft = [c for c in comps if not all(_is_hard(heads[i][0], hard | assigned) for i in c)]
    names = ["{" + ", ".join(sorted({pj.cams[pj.blocks[i].camera].name for i in c})) + "}" for c in comps]
    msg = (f"sequence {seq!r}: the cameras do not form one connected overlap graph "
           f"(no board pose seen by cameras of two groups): components {' '.join(names)}")
    detached: list[int] = []
    if place and len(comps) > 1:
        for c in comps[1:]:
            if c in soft and all(len(heads[i][0]) == 1 and heads[i][0][0][0] not in hard for i in c):
                detached += c
        comps = [c for c in comps if not set(c) <= set(detached)]
        soft = [c for c in soft if c in comps]
    if len(comps) > 1 and soft:
        raise SolveFailed(msg)
    if place:
        for comp in comps:
            _place_component(pj, comp, heads, weight, cands, T, hard, assigned)
    return detached, msg


def _place_component(pj: ParsedJob, comp: list[int], heads: dict[int, tuple[list[Link], list[Link]]],
                     weight: dict[tuple[int, int], int], cands: list[dict[int, list[np.ndarray]]],
                     T: dict[str, np.ndarray | None], hard: set[str], assigned: set[str]) -> None:
    hard_blocks = [i for i in comp if _is_hard(heads[i][0], hard)]
    root = hard_blocks[0] if hard_blocks else max(comp, key=lambda i: (len(cands[i]), -i))
    B: dict[int, np.ndarray] = {}
    for i in comp:
        Bi = compose_links(heads[i][1], T)
        if Bi is None:
            log.warning("block data[%d]: transforms after the sequence have no value: identity used",
                        pj.blocks[i].index)
            Bi = np.eye(4)
        B[i] = Bi
    A: dict[int, np.ndarray] = {}
    root_A = compose_links(heads[root][0], T)
    A[root] = root_A if root_A is not None and hard_blocks else np.eye(4)
    # Prim's maximum spanning tree over shared frames
    heap: list[tuple[int, int, int]] = []
    def push(a: int) -> None:
        for b in comp:
            if b not in A:
                w = weight.get((a, b), weight.get((b, a), 0))
                if w > 0:
                    heapq.heappush(heap, (-w, a, b))
    push(root)
    while heap:
        _, a, b = heapq.heappop(heap)
        if b in A:
            continue
        if _is_hard(heads[b][0], hard) and hard_blocks:
            A[b] = compose_links(heads[b][0], T)  # type: ignore[assignment]
        else:
            fid, Ms, n_shared = edge_candidates(stack_of(cands[a]), stack_of(cands[b]),
                                                geometry.invert(B[b]) @ B[a])
            M, n_in = consensus_stack(fid, Ms, n_shared)
            log.debug("edge %s -> %s: %d of %d shared frames agree", pj.cams[pj.blocks[a].camera].name,
                      pj.cams[pj.blocks[b].camera].name, n_in, n_shared)
            A[b] = M @ A[a]
        push(b)
    if not hard_blocks:
        offsets = []
        for i in comp:
            val = compose_links(heads[i][0], T)
            if val is not None and heads[i][0]:
                offsets.append(geometry.invert(A[i]) @ val)
        if offsets:
            G = mean_transform(offsets)
            A = {i: a @ G for i, a in A.items()}
    order = [root] + [i for i in A if i != root]
    for i in order:
        _assign_head(heads[i][0], A[i], T, assigned)


def _assign_head(links: list[Link], A: np.ndarray, T: dict[str, np.ndarray | None],
                 assigned: set[str]) -> None:
    free = [k for k, (name, _, _) in enumerate(links) if name not in assigned]
    if not free:
        return
    last = free[-1]
    for k in free[:-1]:
        name = links[k][0]
        if T.get(name) is None:
            T[name] = np.eye(4)
        assigned.add(name)
    pre = compose_links(links[:last], T)
    post = compose_links(links[last + 1:], T)
    assert pre is not None and post is not None
    P = geometry.invert(pre) @ A @ geometry.invert(post)
    name, _, direct = links[last]
    T[name] = P if direct else geometry.invert(P)
    assigned.add(name)


def _init_frames(pj: ParsedJob, seq: str, blocks: list[int], cands: list[dict[int, list[np.ndarray]]],
                 values: list[np.ndarray], T: dict[str, np.ndarray | None],
                 frames: np.ndarray | None = None, views: FrameViews | None = None,
                 score_only: bool = False) -> tuple[dict[int, np.ndarray], float]:
    """Each frame's pose (the candidate of the smallest capped reprojection score over the views
    of ``blocks``, all candidates scored at once) and the summed score of the chosen ones
    (``frames``: of those frames only). ``views``: the rows of ``blocks`` at ``T``
    (``identity_missing``), when the caller has them; ``score_only``: the score alone (no poses)."""
    out, total, _ = _init_frames_scored(pj, seq, blocks, cands, values, T, frames, views, score_only)
    return out, total


def _part_score(best: tuple[np.ndarray, np.ndarray], frames: np.ndarray) -> float:
    """The summed score of ``frames`` from a scoring's chosen candidates ((frame ids ascending,
    their scores), :func:`_init_frames_scored`): to the bit the score :func:`_init_frames` gives
    for those frames with the same views (the same candidates' scores, added in the same order)."""
    fid, sc = best
    return float(sc[np.isin(fid, frames)].sum())


def _init_frames_scored(pj: ParsedJob, seq: str, blocks: list[int], cands: list[dict[int, list[np.ndarray]]],
                        values: list[np.ndarray], T: dict[str, np.ndarray | None],
                        frames: np.ndarray | None = None, views: FrameViews | None = None,
                        score_only: bool = False
                        ) -> tuple[dict[int, np.ndarray], float, tuple[np.ndarray, np.ndarray]]:
    """:func:`_init_frames` and the chosen candidates' scores per frame (frame ids ascending, the
    frames of a constant sequence left out)."""
    spec = pj.seqs[seq]
    fv = views if views is not None else FrameViews(pj, seq, values, T, blocks=blocks, frames=frames,
                                                    identity_missing=True)
    ids = fv.ids if frames is None or views is None else np.intersect1d(fv.ids, frames)
    out: dict[int, np.ndarray] = {}
    opt_f: list[np.ndarray] = []
    opt_S: list[np.ndarray] = []
    opt_rank: list[np.ndarray] = []   # (block position, candidate): the order ties resolve in
    for pos, i in enumerate(blocks):
        ta, tb = chain_values(pj.blocks[i].chain, T)
        Ainv = geometry.invert(ta) if ta is not None else np.eye(4)
        Binv = geometry.invert(tb) if tb is not None else np.eye(4)
        st = stack_of(cands[i])
        if not len(st.C):
            continue
        fs, k, C = st.cand_frames, st.cand_place, st.C
        if frames is not None:   # the candidates of those frames only
            of = np.isin(fs, ids)
            fs, k, C = fs[of], k[of], C[of]
        S = Ainv @ C @ Binv
        if spec.height_m is not None:
            S = flatten_pose(S, spec.height_m)
        opt_f.append(fs)
        opt_S.append(S)
        opt_rank.append(pos * 1000 + k)
    if spec.constant:
        out = {f: spec.values[f] for f in ids.tolist() if f in spec.values}
    if not opt_f:
        return out, 0.0, (np.zeros(0, dtype=np.int64), np.zeros(0))
    f_all, S_all, rank = np.concatenate(opt_f), np.concatenate(opt_S), np.concatenate(opt_rank)
    keep = np.isin(f_all, ids) & ~np.isin(f_all, np.fromiter(out, dtype=np.int64, count=len(out)))
    f_all, S_all, rank = f_all[keep], S_all[keep], rank[keep]
    scores = fv.score(f_all, S_all)
    order = np.lexsort((rank, scores, f_all))   # per frame: smallest score, first option on ties
    f_s = f_all[order]
    first = np.flatnonzero(np.r_[True, f_s[1:] != f_s[:-1]]) if len(f_s) else np.zeros(0, dtype=int)
    best = (f_s[first], scores[order[first]])
    if score_only:
        return {}, float(best[1].sum()), best
    chosen = {int(f_all[j]): S_all[j] for j in order[first]}
    chosen.update(out)
    seen: dict[int, None] = {}
    for i in blocks:   # the frames in the order the blocks see them (as the problem is built)
        seen.update(dict.fromkeys(np.unique(pj.blocks[i].frame).tolist()))
    return {f: chosen[f] for f in seen if f in chosen}, float(best[1].sum()), best
