"""The solver's numpy scatter-sum operators (solver/scatter.py) and its small SPD solve
(normal._spd_solve), against independent references: a plain ``np.add.at`` loop and scipy's CSR
product (which the operators replace on the solve path), scipy's Cholesky solve; and the whole
``pixart solve`` of the sample must not import scipy (its import is a fifth of the command)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse as sp

from pixart_cli.solver import normal
from pixart_cli.solver.scatter import Scatter

ROOT = Path(__file__).resolve().parents[1]


def _random_operator(rng: np.random.Generator, R: int, C: int, fill: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of a 0/1 matrix with at most one 1 per column, about ``fill`` of the columns
    used, in shuffled order (as the solver builds them: not sorted by row)."""
    cols = np.flatnonzero(rng.random(C) < fill) if R else np.zeros(0, dtype=np.int64)
    rows = rng.integers(0, R, len(cols)) if R else np.zeros(0, dtype=np.int64)
    perm = rng.permutation(len(cols))
    return rows[perm], cols[perm]


def _add_at(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int], x: np.ndarray
            ) -> np.ndarray:
    """Reference: out[r] += x[c] one pair at a time, columns ascending (np.add.at is
    unbuffered and goes in index order)."""
    order = np.argsort(cols, kind="stable")
    out = np.zeros((shape[0],) + x.shape[1:])
    np.add.at(out, rows[order], x[cols[order]])
    return out


def _csr(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]) -> sp.csr_matrix:
    m = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=shape)
    m.sort_indices()
    return m


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("tail", [(), (1,), (6,), (3, 4)])
def test_matmul_equals_add_at_and_csr(seed: int, tail: tuple[int, ...]) -> None:
    """Random operators with empty rows and zero columns, on (C,), (C, 1), (C, 6), (C, 3, 4)
    arrays: the same numbers as the one-pair-at-a-time reference and as scipy's CSR product,
    bit for bit (all three add a row's columns in ascending order from 0)."""
    rng = np.random.default_rng(seed)
    R = int(rng.integers(1, 60))
    C = int(rng.integers(1, 400))
    rows, cols = _random_operator(rng, R, C, fill=rng.uniform(0.3, 1.0))
    S = Scatter(rows, cols, (R, C))
    x = rng.normal(size=(C,) + tail) * 10.0 ** rng.integers(-8, 8, size=(C,) + tail)
    got = S @ x
    assert got.shape == (R,) + tail
    ref = _add_at(rows, cols, (R, C), x)
    np.testing.assert_array_equal(got, ref)
    if len(tail) <= 1:   # scipy's sparse product takes 1-D and 2-D operands only
        np.testing.assert_array_equal(got, _csr(rows, cols, (R, C)) @ x)
    np.testing.assert_array_equal(S.toarray(), _csr(rows, cols, (R, C)).toarray())


@pytest.mark.parametrize("seed", range(4))
def test_csr_structure_matches_scipy(seed: int) -> None:
    """``indptr``, ``indices`` (columns ascending within a row) and ``counts`` are scipy's
    sorted CSR structure of the same matrix (what groups._view_rows reads)."""
    rng = np.random.default_rng(100 + seed)
    R, C = int(rng.integers(1, 40)), int(rng.integers(1, 300))
    rows, cols = _random_operator(rng, R, C, fill=0.7)
    S = Scatter(rows, cols, (R, C))
    ref = _csr(rows, cols, (R, C))
    np.testing.assert_array_equal(S.indptr, ref.indptr)
    np.testing.assert_array_equal(S.indices, ref.indices)
    np.testing.assert_array_equal(S.counts, np.diff(ref.indptr))
    assert S.nnz == ref.nnz


def test_full_identity_order_and_repeated_widths() -> None:
    """Every column used, already in row order (the solver's ``to_frame`` of views), and the
    same operator applied to arrays of several widths in turn (cached bin indices per width)."""
    rng = np.random.default_rng(7)
    rows = np.repeat(np.arange(50), rng.integers(1, 5, 50))
    C = len(rows)
    S = Scatter(rows, np.arange(C), (50, C))
    for m in (6, 36, 6, 1, 36):
        x = rng.normal(size=(C, m))
        np.testing.assert_array_equal(S @ x, _add_at(rows, np.arange(C), (50, C), x))


def test_edge_cases() -> None:
    """No ones at all, zero rows or columns, zero-width operands, integer operands, and
    non-finite values in columns without a 1 (they must not reach any row)."""
    empty = Scatter(np.zeros(0), np.zeros(0), (5, 4))
    x = np.full((4, 3), np.nan)
    np.testing.assert_array_equal(empty @ x, np.zeros((5, 3)))
    assert empty.nnz == 0 and empty.counts.tolist() == [0] * 5
    np.testing.assert_array_equal(Scatter(np.zeros(0), np.zeros(0), (3, 0)) @ np.zeros((0, 2)),
                                  np.zeros((3, 2)))
    assert (Scatter(np.zeros(0), np.zeros(0), (0, 3)) @ np.ones(3)).shape == (0,)
    S = Scatter(np.array([2, 0]), np.array([3, 1]), (4, 5))
    x = np.array([[np.inf], [1.5], [np.nan], [-2.0], [np.inf]])
    np.testing.assert_array_equal(S @ x, [[1.5], [0.0], [-2.0], [0.0]])
    np.testing.assert_array_equal(S @ np.zeros((5, 0)), np.zeros((4, 0)))
    got = S @ np.arange(5)
    assert got.dtype == np.float64
    np.testing.assert_array_equal(got, [1.0, 0.0, 3.0, 0.0])


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="more than one 1"):
        Scatter(np.array([0, 1]), np.array([2, 2]), (2, 3))
    with pytest.raises(ValueError, match="outside"):
        Scatter(np.array([2]), np.array([0]), (2, 3))
    with pytest.raises(ValueError, match="outside"):
        Scatter(np.array([0]), np.array([-1]), (2, 3))
    with pytest.raises(ValueError, match="differ in length"):
        Scatter(np.array([0, 1]), np.array([0]), (2, 3))
    with pytest.raises(ValueError, match="cannot multiply"):
        Scatter(np.array([0]), np.array([0]), (2, 3)) @ np.ones((4, 2))


def _spd(rng: np.random.Generator, n: int, cond: float) -> np.ndarray:
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    S = (Q * np.geomspace(1.0, 1.0 / cond, n)) @ Q.T
    S = 0.5 * (S + S.T)
    S[np.triu_indices(n, 1)] *= 1.0 + 1e-15 * rng.normal(size=n * (n - 1) // 2)  # as assembled:
    return S                                                     # symmetric up to rounding only


@pytest.mark.parametrize("n,cond", [(1, 1.0), (12, 1e3), (60, 1e8), (190, 1e6), (420, 1e6)])
def test_spd_solve_matches_scipy_cholesky(n: int, cond: float) -> None:
    """The step agrees with scipy's Cholesky solve to rounding times the condition number
    (both backward stable: relative error ~ cond * 1e-16, with margin), below and above the
    size from which scipy itself is used."""
    rng = np.random.default_rng(n)
    S = _spd(rng, n, cond)
    rhs = rng.normal(size=n)
    ref = scipy.linalg.cho_solve(scipy.linalg.cho_factor(S, lower=True), rhs)
    got = normal._spd_solve(S, rhs)
    assert np.linalg.norm(got - ref) <= 1e-13 * cond * np.linalg.norm(ref)


def test_spd_solve_falls_back_to_least_squares() -> None:
    """Not positive definite (a zero row and column, an indefinite matrix): the minimum-norm
    least-squares solution, as before; an empty system gives an empty step."""
    rng = np.random.default_rng(3)
    A = rng.normal(size=(9, 6))
    S = A.T @ A
    S[2, :] = 0.0
    S[:, 2] = 0.0
    rhs = rng.normal(size=6)
    rhs[2] = 0.0
    got = normal._spd_solve(S, rhs)
    np.testing.assert_allclose(got, np.linalg.pinv(S) @ rhs, rtol=1e-10, atol=1e-12)
    assert got[2] == pytest.approx(0.0, abs=1e-12)
    ind = np.diag([2.0, -1.0, 3.0])
    np.testing.assert_allclose(normal._spd_solve(ind, np.array([2.0, 1.0, 3.0])), [1.0, -1.0, 1.0])
    assert normal._spd_solve(np.zeros((0, 0)), np.zeros(0)).shape == (0,)


def test_sample_solve_does_not_import_scipy(tmp_path: Path) -> None:
    """The whole ``pixart solve`` of the bundled sample runs without scipy (and ends well)."""
    code = (
        "import sys\n"
        "from pixart_cli.cli import cli\n"
        "try:\n"
        f"    cli(['solve', {str(ROOT / 'samples' / 'out' / 'job.json')!r}, '-o', "
        f"{str(tmp_path / 'r.json')!r}, '-q'], standalone_mode=False)\n"
        "except SystemExit as e:\n"
        "    assert not e.code, e.code\n"
        "print('SCIPY=' + ','.join(sorted(m for m in sys.modules if m.split('.')[0] == 'scipy')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=tmp_path, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "SCIPY=\n" in out.stdout, out.stdout
    assert (tmp_path / "r.json").stat().st_size > 0
