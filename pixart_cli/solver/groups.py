"""The groups of observation blocks evaluated together and the views of each sequence, with the
index arrays precomputed for the batched evaluation and Schur step (:mod:`layout` builds them;
docs/solver.md)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pixart_cli.solver.scatter import Scatter

if TYPE_CHECKING:
    from pixart_cli.solver.layout import Layout


@dataclass
class SeqViews:
    """The views of one non-constant sequence: every (block, free frame) pair of a block with
    global columns, in the order of ``blocks`` and within a block in ``BlockIndex.kidx`` order (so
    block b's views are ``offset[b]:offset[b] + len(kidx)``).

    ``block`` (V,) and ``frame`` (V,) index the views; ``gpad`` (V, G) the global columns of each
    view's block padded with ``n_global`` (a dummy column dropped after accumulation), G the
    largest block width; ``pa``, ``pb`` (P,) every pair of distinct views of the same frame
    (``pa < pb``); ``blocks`` the blocks with views (sorted by camera and columns), ``runs``
    (first, end view) of consecutive blocks with the same columns, and ``scatter`` the flat
    indices into the padded (F+1, F+1) matrix of first each run's (G, G) self-product (its views
    with themselves), then each pair's (G, G) product transposed (rows of view ``pb``, columns of
    view ``pa``); ``to_frame`` (K, V) sums view rows into frames (:class:`scatter.Scatter`).
    Sizes are linear in the number of observations: no (frames x frames) or (cameras^2 x frames)
    array exists."""

    block: np.ndarray
    frame: np.ndarray
    offset: dict[int, int]
    gpad: np.ndarray
    G: int
    pa: np.ndarray
    pb: np.ndarray
    blocks: list[int]
    runs: list[tuple[int, int]]
    scatter: np.ndarray
    to_frame: Scatter


def seq_views(layout: Layout, s: int) -> SeqViews:
    """Build the :class:`SeqViews` of sequence ``s``."""
    F = layout.n_global
    blocks = sorted((b for b, blk in enumerate(layout.problem.blocks)
                     if blk.seq == s and len(layout.blocks[b].gcols)),
                    key=lambda b: (run_key(layout, b), b))
    G = max((len(layout.blocks[b].gcols) for b in blocks), default=0)
    offset: dict[int, int] = {}
    vb: list[np.ndarray] = []
    vf: list[np.ndarray] = []
    n = 0
    for b in blocks:
        kidx = layout.blocks[b].kidx
        offset[b] = n
        n += len(kidx)
        vb.append(np.full(len(kidx), b, dtype=np.int64))
        vf.append(kidx)
    block = np.concatenate(vb) if vb else np.zeros(0, dtype=np.int64)
    frame = np.concatenate(vf) if vf else np.zeros(0, dtype=np.int64)
    gpad = np.full((n, G), F, dtype=np.int64)
    for b in blocks:
        gc = layout.blocks[b].gcols
        o = offset[b]
        gpad[o:o + len(layout.blocks[b].kidx), :len(gc)] = gc
    # unordered pairs of distinct views on the same frame: sort by frame, pair each view with
    # the ones after it in its run (runs are at most the number of blocks long)
    order = np.argsort(frame, kind="stable")
    fs = frame[order]
    pa_l: list[np.ndarray] = [np.zeros(0, dtype=np.int64)]
    pb_l: list[np.ndarray] = [np.zeros(0, dtype=np.int64)]
    d = 1
    while d < len(fs):
        same = np.flatnonzero(fs[d:] == fs[:-d])
        if not len(same):
            break
        pa_l.append(order[same])
        pb_l.append(order[same + d])
        d += 1
    pa = np.concatenate(pa_l)
    pb = np.concatenate(pb_l)
    swap = pa > pb
    pa, pb = np.where(swap, pb, pa), np.where(swap, pa, pb)
    n1 = F + 1
    # runs of consecutive blocks with the same columns: their views' self-products are summed
    # together (``runs``: (first view, end view))
    runs: list[tuple[int, int]] = []
    run_cols: list[np.ndarray] = []
    prev: tuple | None = None
    for b in blocks:
        gc = layout.blocks[b].gcols
        o, k = offset[b], len(layout.blocks[b].kidx)
        if runs and prev == tuple(gc.tolist()):
            runs[-1] = (runs[-1][0], o + k)
        else:
            runs.append((o, o + k))
            run_cols.append(gc)
        prev = tuple(gc.tolist())
    gb = np.full((len(runs), G), F, dtype=np.int64)
    for i, gc in enumerate(run_cols):
        gb[i, :len(gc)] = gc
    scatter = np.concatenate([(gb[:, :, None] * n1 + gb[:, None, :]).ravel(),
                              (gpad[pb][:, :, None] * n1 + gpad[pa][:, None, :]).ravel()])
    K = layout.seq_nfree[s]
    to_frame = Scatter(frame, np.arange(n), (K, n))
    return SeqViews(block, frame, offset, gpad, G, pa, pb, blocks, runs, scatter, to_frame)


@dataclass
class BlockGroup:
    """Blocks evaluated together: same sequence and the same chain shape (link kinds and
    directions), their observations concatenated in block order (block ``blocks[i]`` holds
    ``start[i]:start[i + 1]``). ``pose_index[i]`` (N,) is the global pose of chain link i per
    observation (None for the sequence link); ``link_col[i]`` (N,) the offset of that link's 6
    columns in the observation's block columns, -1 when the pose is constant. ``frame``, ``X``,
    ``uv``, ``inv_s``, ``used`` are the blocks' arrays concatenated; ``G`` the widest block."""

    blocks: list[int]
    start: np.ndarray
    chain: list[tuple[str, bool]]
    seq: int
    dof: int
    pose_index: list[np.ndarray | None]
    link_col: list[np.ndarray]
    frame: np.ndarray
    X: np.ndarray
    uv: np.ndarray
    inv_s: np.ndarray
    used: np.ndarray
    G: int
    runs: list[tuple[int, int, int]] | None = None  # (first obs, end obs, first block index) of
    #                                                 consecutive blocks with one camera and columns
    hgg_scatter: np.ndarray | None = None          # (n_runs * G * G,) into the (F+1)^2 matrix
    run_gcols: np.ndarray | None = None            # (n_runs, G) each run's global columns (F: pad)
    to_frame: Scatter | None = None                # (K, N): observations into free frames
    to_view: Scatter | None = None                 # (V, N): observations into the seq's views
    view_rows: np.ndarray | None = None            # (V_g, P) the group's views' observations
    view_seq: np.ndarray | None = None             # (V_g,) their indices among the seq's views
    view_to_frame: Scatter | None = None           # (K, V_g) views into free frames
    rest_to_frame: Scatter | None = None           # (K, N) observations in no view, or None
    view_contiguous: bool = False                  # view_rows is arange(N): views are blocks of
    #                                                P consecutive observations (no gather)
    run_model: str | None = None                   # the one camera model of all runs, or None
    run_cam_cols: np.ndarray | None = None         # the free intrinsics shared by all runs (None:
    #                                                they differ between runs)
    link_fast: list[int | None] | None = None      # per link: its one column offset when every
    #                                                observation with the pose free has it there
    #                                                and the others only padding (else None)


def group_indices(layout: Layout, g: BlockGroup) -> None:
    """The precomputed scatter indices of a group (needs ``layout.views``)."""
    F = layout.n_global
    N = len(g.frame)
    gb = np.full((len(g.blocks), g.G), F, dtype=np.int64)
    for i, b in enumerate(g.blocks):
        gb[i, :len(layout.blocks[b].gcols)] = layout.blocks[b].gcols
    # runs of consecutive blocks with the same camera, columns and link columns (the groups are
    # sorted so): projected with one call, their Hgg summed in one product
    runs: list[tuple[int, int, int]] = []
    for i, b in enumerate(g.blocks):
        key = run_key(layout, b)
        if runs and run_key(layout, g.blocks[runs[-1][2]]) == key:
            runs[-1] = (runs[-1][0], int(g.start[i + 1]), runs[-1][2])
        else:
            runs.append((int(g.start[i]), int(g.start[i + 1]), i))
    g.runs = runs
    gr = gb[[r[2] for r in runs]] if runs else gb[:0]
    g.hgg_scatter = (gr[:, :, None] * (F + 1) + gr[:, None, :]).ravel()
    g.run_gcols = gr
    _run_shapes(layout, g)
    vw = layout.views[g.seq]
    if not g.dof or vw is None:
        return
    bidx = np.concatenate([layout.blocks[b].bidx for b in g.blocks])
    m = np.flatnonzero(bidx >= 0)
    K = layout.seq_nfree[g.seq]
    g.to_frame = Scatter(bidx[m], m, (K, N))
    rows: list[np.ndarray] = []
    cols: list[np.ndarray] = []
    for i, b in enumerate(g.blocks):
        if b not in vw.offset:
            continue
        bi = layout.blocks[b]
        mb = np.flatnonzero(bi.bidx >= 0)
        pos = np.searchsorted(bi.kidx, bi.bidx[mb])
        rows.append(vw.offset[b] + pos)
        cols.append(int(g.start[i]) + mb)
    r = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
    c = np.concatenate(cols) if cols else np.zeros(0, dtype=np.int64)
    g.to_view = Scatter(r, c, (len(vw.frame), N))
    _view_rows(g, vw, bidx, K)


def _view_rows(g: BlockGroup, vw: SeqViews, bidx: np.ndarray, K: int) -> None:
    """The group's views as padded rows of its observations (``view_rows`` (V_g, P), ``N`` = a
    zero row), their indices among the sequence's views (``view_seq``), the sum of views into
    frames (``view_to_frame`` (K, V_g)) and the observations in no view (``rest_to_frame``, None
    when there are none), for the per-view products of :func:`normal.assemble`."""
    assert g.to_view is not None
    N = len(g.frame)
    tv = g.to_view                                # CSR structure, columns ascending per row
    counts = tv.counts
    gv = np.flatnonzero(counts > 0)
    if not len(gv):
        return
    P = int(counts.max())
    c = counts[gv]
    if len(gv) * P > 2 * int(c.sum()) + 64:   # views of very unequal size: padding would cost more
        return                                # than it saves; the per-observation sums are used
    pos = np.arange(int(c.sum())) - np.repeat(np.cumsum(c) - c, c)
    rows = np.full((len(gv), P), N, dtype=np.int64)
    rows[np.repeat(np.arange(len(gv)), c), pos] = tv.indices[np.repeat(tv.indptr[gv], c) + pos]
    g.view_rows, g.view_seq = rows, gv
    g.view_contiguous = rows.size == N and bool(np.array_equal(rows.ravel(), np.arange(N)))
    g.view_to_frame = Scatter(vw.frame[gv], np.arange(len(gv)), (K, len(gv)))
    in_view = np.zeros(N, dtype=bool)
    in_view[tv.indices] = True
    rest = np.flatnonzero((bidx >= 0) & ~in_view)
    if len(rest):
        g.rest_to_frame = Scatter(bidx[rest], rest, (K, N))


def _run_shapes(layout: Layout, g: BlockGroup) -> None:
    """What lets a group's evaluation skip its per-run loops: one camera model for all runs
    (``run_model``), the same free intrinsics (``run_cam_cols``), and per chain link one column
    offset for all observations (``link_fast``)."""
    assert g.runs is not None
    p = layout.problem
    cams = [p.blocks[g.blocks[i]].camera for _, _, i in g.runs]
    names = {p.cameras[c].model for c in cams}
    g.run_model = names.pop() if len(names) == 1 else None
    ccs = [layout.blocks[g.blocks[i]].cam_cols for _, _, i in g.runs]
    g.run_cam_cols = ccs[0] if ccs and all(np.array_equal(c, ccs[0]) for c in ccs) else None
    nb = np.repeat([len(layout.blocks[b].gcols) for b in g.blocks], np.diff(g.start))
    fast: list[int | None] = []
    for kind, cols in zip((k for k, _ in g.chain), g.link_col, strict=True):
        free = cols >= 0
        if kind == "seq" or not free.any():
            fast.append(None)
            continue
        o = int(cols[free][0])
        ok = bool(np.all(cols[free] == o)) and bool(np.all(nb[~free] <= o))
        fast.append(o if ok else None)
    g.link_fast = fast


def run_key(layout: Layout, b: int) -> tuple:
    """Blocks with equal keys share the camera, the global columns and where each link's go."""
    bi = layout.blocks[b]
    return (layout.problem.blocks[b].camera, tuple(bi.gcols.tolist()), tuple(bi.link_cols))


def groups(layout: Layout) -> list[BlockGroup]:
    """Blocks grouped by sequence and chain shape, in first-appearance order; within a group
    sorted by camera and columns, so that blocks of one camera and columns are consecutive."""
    p = layout.problem
    keys: dict[tuple, list[int]] = {}
    for b, blk in enumerate(p.blocks):
        key = (blk.seq, tuple((lk.kind, bool(lk.direct)) for lk in blk.chain))
        keys.setdefault(key, []).append(b)
    out = []
    for (seq, chain), bs0 in keys.items():
        bs = sorted(bs0, key=lambda b: (run_key(layout, b), b))
        sizes = [len(p.blocks[b].frame) for b in bs]
        start = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        pose_index: list[np.ndarray | None] = []
        link_col: list[np.ndarray] = []
        for i, (kind, _) in enumerate(chain):
            if kind == "seq":
                pose_index.append(None)
                link_col.append(np.full(int(start[-1]), -1, dtype=np.int64))
                continue
            pose_index.append(np.repeat([p.blocks[b].chain[i].index for b in bs], sizes))
            link_col.append(np.repeat([layout.blocks[b].link_cols[i] for b in bs], sizes))

        def cat(name: str, bs: list[int] = bs) -> np.ndarray:
            return np.concatenate([getattr(layout.blocks[b], name) for b in bs])
        frame = np.concatenate([np.asarray(p.blocks[b].frame, dtype=np.int64) for b in bs])
        out.append(BlockGroup(bs, start, list(chain), seq, layout.seq_dof[seq], pose_index,
                              link_col, frame, cat("X"), cat("uv"), cat("inv_s"), cat("used"),
                              max(len(layout.blocks[b].gcols) for b in bs)))
    return out
