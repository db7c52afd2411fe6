"""The filter's connected components (pixart_cli/filter/components.py) against scipy's
``connected_components(directed=False)``: the same number of components and the same label of
every node (so the tracks get the same ids) on random graphs, long chains (a blob tracked for
thousands of frames) and edge cases."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components as scipy_components

from pixart_cli.filter.components import connected_components


def _scipy(n: int, src: np.ndarray, dst: np.ndarray) -> tuple[int, np.ndarray]:
    k, lab = scipy_components(coo_matrix((np.ones(len(src), np.int8), (src, dst)), shape=(n, n)), directed=False)
    return int(k), lab


@pytest.mark.parametrize("seed", range(6))
def test_same_labels_as_scipy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(50):
        n = int(rng.integers(1, 300))
        m = int(rng.integers(0, 2 * n))
        src, dst = rng.integers(0, n, m), rng.integers(0, n, m)
        k, lab = connected_components(n, src, dst)
        k_ref, lab_ref = _scipy(n, src, dst)
        assert k == k_ref and np.array_equal(lab, lab_ref)


def test_tracks_of_the_filter_shape() -> None:
    """Four blob slots per frame, each linked to the same slot 1-3 frames later, some links missing:
    chains of thousands of nodes, edges given in any order and both directions."""
    rng = np.random.default_rng(7)
    n = 4 * 5000
    src = np.arange(n - 12)
    dst = src + 4 * rng.integers(1, 4, len(src))
    keep = rng.random(len(src)) < 0.999
    src, dst = src[keep], dst[keep]
    flip = rng.random(len(src)) < 0.5
    src, dst = np.where(flip, dst, src), np.where(flip, src, dst)
    order = rng.permutation(len(src))
    k, lab = connected_components(n, src[order], dst[order])
    k_ref, lab_ref = _scipy(n, src, dst)
    assert k == k_ref and np.array_equal(lab, lab_ref)


def test_edge_cases() -> None:
    assert connected_components(0, np.zeros(0, int), np.zeros(0, int))[0] == 0
    k, lab = connected_components(3, np.zeros(0, int), np.zeros(0, int))
    assert k == 3 and lab.tolist() == [0, 1, 2]
    k, lab = connected_components(3, np.array([2, 1]), np.array([2, 1]))   # self loops only
    assert k == 3 and lab.tolist() == [0, 1, 2]
    with pytest.raises(ValueError, match="outside"):
        connected_components(2, np.array([0]), np.array([2]))
