"""Connected components of an undirected graph in numpy (the filter's track linking): what
``scipy.sparse.csgraph.connected_components(..., directed=False)`` returns, with the components
numbered in the same order (by their smallest node), without importing scipy.sparse (~0.2 s of
CPU, a fifth of a filter run on the samples).

Hook and jump: every node points to a smaller node of its component (at first itself); each round
hooks, per edge whose ends have different roots, the larger root under the smaller one, then
follows the pointers until every node points at its root. A component's root is then its smallest
node. A chain of L linked frames (a blob tracked for L frames) collapses in log2(L) jumps."""

from __future__ import annotations

import numpy as np


def connected_components(n: int, src: np.ndarray, dst: np.ndarray) -> tuple[int, np.ndarray]:
    """(number of components, component of each of the ``n`` nodes) of the graph with the edges
    ``src[k] -- dst[k]``; components numbered 0, 1, ... in the order of their smallest node."""
    lab = np.arange(n, dtype=np.int64)
    src = np.asarray(src, dtype=np.int64)
    dst = np.asarray(dst, dtype=np.int64)
    if len(src):
        if int(min(src.min(), dst.min())) < 0 or int(max(src.max(), dst.max())) >= n:
            raise ValueError(f"an edge names a node outside 0..{n - 1}")
        while True:
            a, b = lab[src], lab[dst]
            cross = a != b
            if not cross.any():
                break
            np.minimum.at(lab, np.maximum(a[cross], b[cross]), np.minimum(a[cross], b[cross]))
            while True:
                nxt = lab[lab]
                if np.array_equal(nxt, lab):
                    break
                lab = nxt
    roots, comp = np.unique(lab, return_inverse=True)
    return len(roots), comp.astype(np.int64).reshape(-1)
