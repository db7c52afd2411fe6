"""0/1 scatter-sum operators in plain numpy: the (rows x cols) matrix with at most one 1 per
column, applied to a dense (cols, ...) array as ``S @ x`` (row i = the sum of the x rows of its
columns). It replaces scipy.sparse CSR matrices on the solve path (importing scipy.sparse costs
~0.2 s of CPU, a fifth of a small ``pixart solve``).

``S @ x`` is one ``np.bincount`` over the flattened ``x``: every element goes to bin
``row * m + j`` (m the size of an ``x`` row), and bincount adds in input order, so within a row
the columns are added in ascending order starting from 0, exactly as a CSR product with sorted
indices and unit values does: the results equal ``scipy.sparse.csr_matrix @ x`` bit for bit.
(``np.add.reduceat`` over sorted segments was tried: 4-8x slower on the solver's short segments,
and not bitwise equal.) Columns without a 1 go to a dummy bin that is dropped, so non-finite
values there do not leak."""

from __future__ import annotations

import numpy as np

_CACHE_MAX = 1 << 21   # flat bin indices kept per row width up to this many elements (16 MB)


class Scatter:
    """The 0/1 matrix of ``shape`` with ones at ``(rows[i], cols[i])``; no column twice.

    ``row_of`` (C,) is the row of each column's 1 (R, a dummy row, for a column without one).
    ``indptr`` (R + 1,), ``indices`` (nnz,) are its CSR structure with the columns of each row
    ascending (``indices[indptr[i]:indptr[i + 1]]`` are row i's columns) and ``counts`` (R,) the
    columns per row."""

    def __init__(self, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]) -> None:
        rows = np.asarray(rows, dtype=np.int64).ravel()
        cols = np.asarray(cols, dtype=np.int64).ravel()
        R, C = int(shape[0]), int(shape[1])
        if len(rows) != len(cols):
            raise ValueError(f"rows ({len(rows)}) and cols ({len(cols)}) differ in length")
        if len(rows) and (int(rows.min()) < 0 or int(rows.max()) >= R or int(cols.min()) < 0
                          or int(cols.max()) >= C):
            raise ValueError(f"an index lies outside the shape {(R, C)}")
        self.shape = (R, C)
        self.row_of = np.full(C, R, dtype=np.int64)
        self.row_of[cols] = rows
        if len(cols) > 1 and int(np.count_nonzero(self.row_of < R)) != len(cols):
            raise ValueError("a column holds more than one 1")
        self._full = len(cols) == C          # every column has its 1: no dummy bin
        self._flat: dict[int, np.ndarray] = {}
        self._csr: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    @property
    def nnz(self) -> int:
        return self.shape[1] if self._full else int(np.count_nonzero(self.row_of < self.shape[0]))

    def _structure(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._csr is None:
            R = self.shape[0]
            cols = np.flatnonzero(self.row_of < R)
            rows = self.row_of[cols]
            indices = cols[np.argsort(rows, kind="stable")]      # columns ascending per row
            counts = np.bincount(rows, minlength=R).astype(np.int64)
            indptr = np.zeros(R + 1, dtype=np.int64)
            np.cumsum(counts, out=indptr[1:])
            self._csr = (indptr, indices, counts)
        return self._csr

    @property
    def indptr(self) -> np.ndarray:
        return self._structure()[0]

    @property
    def indices(self) -> np.ndarray:
        return self._structure()[1]

    @property
    def counts(self) -> np.ndarray:
        return self._structure()[2]

    def _bins(self, m: int) -> np.ndarray:
        """The bin of every element of a flattened (C, m) array."""
        flat = self._flat.get(m)
        if flat is None:
            flat = (self.row_of[:, None] * m + np.arange(m, dtype=np.int64)).ravel()
            if flat.size <= _CACHE_MAX:
                self._flat[m] = flat
        return flat

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x)
        R, C = self.shape
        if x.ndim == 0 or x.shape[0] != C:
            raise ValueError(f"Scatter of shape {self.shape} cannot multiply an array of shape "
                             f"{x.shape}")
        tail = x.shape[1:]
        m = int(np.prod(tail, dtype=np.int64))
        if not m or not C:
            return np.zeros((R,) + tail)
        nbins = (R if self._full else R + 1) * m
        if m == 1:
            out = np.bincount(self.row_of, x.ravel(), minlength=nbins)
        else:
            out = np.bincount(self._bins(m), x.ravel(), minlength=nbins)
        return out[:R * m].reshape((R,) + tail)

    def toarray(self) -> np.ndarray:
        """The dense matrix (for tests and debugging)."""
        out = np.zeros(self.shape)
        cols = np.flatnonzero(self.row_of < self.shape[0])
        out[self.row_of[cols], cols] = 1.0
        return out
