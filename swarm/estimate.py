"""Plume reconstruction from beam measurements, and the plume error metric.

The thesis' regularised least squares (THESIS.md §4): the measuring matrix ``M`` with a
diagonal regularisation ``R = r*I`` stacked beneath it, zeros beneath ``y``,

    x_hat = argmin || [M; r I] x - [y; 0] ||^2,

solved with LSQR. The stacked system is formed explicitly (rather than LSQR's ``damp``)
so that a warm start from the previous estimate still solves exactly this problem:
LSQR's ``damp`` would regularise the correction ``x - x0`` instead of ``x``. Its normal
equations are ``(M^T M + r^2 I) x = M^T y``; for the thesis' r = 1 that is the thesis'
``(M^T M + R)^-1 M^T y``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import lsqr


class Reconstruction:
    """Growing measurement system and its regularised least-squares estimate.

    Parameters
    ----------
    n_state : int
        Length of the state vector (free voxels).
    r : float
        Regularisation factor (> 0; thesis r = 1).
    atol, btol : float
        LSQR stopping tolerances.
    iter_lim : int
        LSQR iteration cap per solve.
    """

    def __init__(self, n_state: int, r: float = 1.0, atol: float = 1e-6, btol: float = 1e-6,
                 iter_lim: int = 2000):
        if r <= 0:
            raise ValueError("r must be > 0")
        self.n_state = n_state
        self.r = float(r)
        self.atol, self.btol, self.iter_lim = atol, btol, iter_lim
        self._data = np.empty(1024)
        self._cols = np.empty(1024, dtype=np.int32)
        self._indptr = [0]
        self._y: list[float] = []
        self._nnz = 0
        self.x = np.zeros(n_state)
        self.crossings = np.zeros(n_state)
        self.iterations = 0
        self._dirty = False

    @property
    def n_beams(self) -> int:
        return len(self._y)

    def add(self, row: sp.csr_matrix, y: float) -> None:
        """Append one measurement: a (1, n_state) row and its value ``y``."""
        cols, data = row.indices, row.data
        need = self._nnz + cols.size
        if need > self._data.size:
            cap = max(need, 2 * self._data.size)
            self._data = np.resize(self._data, cap)
            self._cols = np.resize(self._cols, cap)
        self._data[self._nnz:need] = data
        self._cols[self._nnz:need] = cols
        self._nnz = need
        self._indptr.append(need)
        self._y.append(float(y))
        self.crossings[cols] += 1.0
        self._dirty = True

    def matrix(self) -> sp.csr_matrix:
        """The measuring matrix ``M`` (n_beams, n_state), lengths in metres."""
        return sp.csr_matrix((self._data[:self._nnz], self._cols[:self._nnz],
                              np.asarray(self._indptr)), shape=(self.n_beams, self.n_state))

    def values(self) -> np.ndarray:
        """The measurement vector ``y`` (n_beams,)."""
        return np.asarray(self._y)

    def solve(self) -> np.ndarray:
        """Update and return the estimate (n_state,), warm-started from the last one."""
        if not self._dirty:
            return self.x
        n, nnz = self.n_state, self._nnz
        # [M; r I] assembled straight from the row buffers (no copy through vstack)
        a = sp.csr_matrix((np.concatenate([self._data[:nnz], np.full(n, self.r)]),
                           np.concatenate([self._cols[:nnz], np.arange(n, dtype=np.int32)]),
                           np.concatenate([np.asarray(self._indptr), nnz + np.arange(1, n + 1)])),
                          shape=(self.n_beams + n, n))
        b = np.concatenate([self.values(), np.zeros(n)])
        out = lsqr(a, b, atol=self.atol, btol=self.btol, iter_lim=self.iter_lim, x0=self.x)
        self.x = out[0]
        self.iterations += int(out[2])
        self._dirty = False
        return self.x

    def variance(self) -> np.ndarray:
        """Diagonal of the covariance ``(M^T M + r^2 I)^-1`` (n_state,).

        Dense Cholesky: O(n_state^3); the thesis found this term too slow for its benefit,
        and so it is optional (cost weight ``v``).
        """
        from scipy.linalg import cho_factor, cho_solve

        m = self.matrix()
        normal = (m.T @ m).toarray() + self.r ** 2 * np.eye(self.n_state)
        factor = cho_factor(normal, lower=True, check_finite=False)
        inv = cho_solve(factor, np.eye(self.n_state), check_finite=False)
        return np.diag(inv).copy()


def plume_error(x_hat: np.ndarray, x_true: np.ndarray) -> float:
    """Normalised RMS error of an estimate (THESIS.md §4).

    ``sqrt(mean((x_hat - x)^2)) / sqrt(mean(x^2))`` over the state vector.

    Parameters
    ----------
    x_hat, x_true : (n_state,) float

    Returns
    -------
    float
        0 is perfect; the all-zero estimate scores 1.
    """
    x_hat = np.asarray(x_hat, dtype=np.float64)
    x_true = np.asarray(x_true, dtype=np.float64)
    return float(np.sqrt(np.mean((x_hat - x_true) ** 2)) / np.sqrt(np.mean(x_true ** 2)))
