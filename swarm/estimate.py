"""Plume reconstruction from beam measurements, and the plume error metric.

The thesis' regularised least squares (docs/method.md §4): the measuring matrix ``M`` with a
diagonal regularisation ``R = r*I`` stacked beneath it, zeros beneath ``y``,

    x_hat = argmin || [M; r I] x - [y; 0] ||^2,

solved with LSQR. The stacked system is formed explicitly (rather than LSQR's ``damp``)
so that a warm start from the previous estimate still solves exactly this problem:
LSQR's ``damp`` would regularise the correction ``x - x0`` instead of ``x``. Its normal
equations are ``(M^T M + r^2 I) x = M^T y``; for the thesis' r = 1 that is the thesis'
``(M^T M + R)^-1 M^T y``.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import lsqr

from swarm.errors import InputError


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
        self._empty_rows()

    def _empty_rows(self) -> None:
        """The growing system's row buffers, estimate and counters, empty."""
        self._data = np.empty(1024)
        self._cols = np.empty(1024, dtype=np.int32)
        self._indptr = [0]
        self._y: list[float] = []
        self._reading_sq = 0.0
        self._nnz = 0
        self.x = np.zeros(self.n_state)
        self.crossings = np.zeros(self.n_state)
        self.iterations = 0
        self._dirty = False

    @property
    def n_beams(self) -> int:
        return len(self._y)

    def add(self, row: sp.csr_matrix, y: float, reading: float | None = None) -> None:
        """Append one measurement: a (1, n_state) row and its value ``y``.

        ``reading`` is the instrument's value before the background was removed
        (defaults to ``y``); the smooth reconstruction's model error scales with it."""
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
        self._reading_sq += float(y if reading is None else reading) ** 2
        self.crossings[cols] += 1.0
        self._dirty = True

    def matrix(self) -> sp.csr_matrix:
        """The measuring matrix ``M`` (n_beams, n_state), lengths in metres."""
        return sp.csr_matrix((self._data[:self._nnz], self._cols[:self._nnz],
                              np.asarray(self._indptr)), shape=(self.n_beams, self.n_state))

    def values(self) -> np.ndarray:
        """The measurement vector ``y`` (n_beams,)."""
        return np.asarray(self._y)

    def set_values(self, y: np.ndarray) -> None:
        """Replace the measurement vector (n_beams,) of the rows added so far (an estimated
        background re-subtracted, swarm.ambient); the next solve warm-starts as usual."""
        y = np.asarray(y, float)
        if y.shape != (self.n_beams,):
            raise ValueError(f"set_values: expected {self.n_beams} values, got shape {y.shape}")
        self._y = [float(v) for v in y]
        self._dirty = True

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
        and so it is optional (cost weight ``v``). With ``L L^T`` the normal matrix, the
        diagonal of its inverse is the column sums of ``(L^-1)^2``: a triangular inverse
        (a third of the flops of solving for every column of the identity).
        """
        from scipy.linalg.lapack import dpotrf, dtrtri

        m = self.matrix()
        normal = (m.T @ m).toarray() + self.r ** 2 * np.eye(self.n_state)
        chol, info = dpotrf(normal, lower=1, clean=1, overwrite_a=1)
        if info == 0:
            chol, info = dtrtri(chol, lower=1, overwrite_c=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"normal matrix not positive definite (LAPACK info {info})")
        return np.einsum("ij,ij->j", chol, chol)


def plume_error(x_hat: np.ndarray, x_true: np.ndarray) -> float:
    """Normalised RMS error of an estimate (docs/method.md §4).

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


def _neighbour_pairs(world) -> tuple[np.ndarray, np.ndarray]:
    """Face-neighbouring pairs of state voxels (tails, heads), state indices, both (E,)."""
    nz, ny, nx = world.shape
    sov = world.state_of_voxel.reshape(nz, ny, nx)
    heads, tails = [], []
    for axis in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        a, b = sov[tuple(lo)].ravel(), sov[tuple(hi)].ravel()
        keep = (a >= 0) & (b >= 0)
        tails.append(a[keep])
        heads.append(b[keep])
    return np.concatenate(tails), np.concatenate(heads)


def gradient_operator(world, length_m: float) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """First differences between face-neighbouring free voxels, and the prior precision.

    Only pairs of voxels that are both in the state vector get a difference, so the prior
    never smooths across an obstacle.

    Parameters
    ----------
    world : swarm.world.World
    length_m : float
        Correlation length of the prior, metres: the nugget ``eps = (voxel_m / length_m)^2``
        makes ``A = G^T G + eps I`` invertible, a Matern-like GMRF whose correlations decay
        over about ``length_m`` (Lindgren, Rue & Lindstrom, JRSS-B 73, 2011).

    Returns
    -------
    G : (E, n_state) csr
        +1 / -1 per neighbouring pair, dimensionless (per voxel edge).
    A : (n_state, n_state) csc
        ``G^T G + eps I``.
    """
    tails, heads = _neighbour_pairs(world)
    e = tails.size
    g = sp.csr_matrix((np.r_[np.ones(e), -np.ones(e)], (np.r_[np.arange(e), np.arange(e)],
                                                          np.r_[heads, tails])),
                      shape=(e, world.n_state))
    eps = (world.voxel_m / float(length_m)) ** 2
    a = (g.T @ g + eps * sp.identity(world.n_state)).tocsc()
    return g, a


DENSE_MAX_STATE = 6000
"""The most unknowns a dense covariance is kept for (288 MB a matrix). Above it (a 0.5 m
world has 32 000 voxels: 8 GB a matrix) the covariance computations work in an
aggregation basis (:func:`aggregation_basis`)."""


def aggregation_basis(world, max_columns: int = DENSE_MAX_STATE,
                      cube: int | None = None) -> tuple[sp.csr_matrix, int]:
    """Piecewise-constant aggregates of the state voxels, for a low-rank covariance.

    The grid is cut into cubes of ``f^3`` voxels, the smallest ``f >= 2`` that leaves at
    most ``max_columns`` aggregates (or ``f = cube`` if given); each aggregate is one face-connected piece of a cube's
    free voxels, so no aggregate reaches across an obstacle. Fields that are constant on
    each aggregate, ``u = P v``, span a subspace of rank ``r``; restricted to it the prior
    ``N(0, A^-1)`` becomes ``N(0, (P^T A P)^-1)`` (a Galerkin coarse space, as in
    aggregation multigrid: Vanek, Mandel & Brezina, Computing 56, 1996; a projected-process
    approximation of the covariance: Quinonero-Candela & Rasmussen, JMLR 6, 2005).

    Returns
    -------
    P : (n_state, r) csr
        One 1 per row: the aggregate of each voxel.
    f : int
        Cube edge, voxels.
    """
    from scipy.sparse.csgraph import connected_components

    n = world.n_state
    nz, ny, nx = world.shape
    flat = world.voxel_of_state
    k, rem = np.divmod(flat, ny * nx)
    j, i = np.divmod(rem, nx)
    tails, heads = _neighbour_pairs(world)
    for f in [cube] if cube else range(2, max(nz, ny, nx) + 1):
        cell = ((k // f) * (ny // f + 1) + j // f) * (nx // f + 1) + i // f
        inside = cell[tails] == cell[heads]
        graph = sp.csr_matrix((np.ones(int(inside.sum())), (tails[inside], heads[inside])), shape=(n, n))
        r, labels = connected_components(graph, directed=False)
        if r <= max_columns or f == max(nz, ny, nx):
            break
    return sp.csr_matrix((np.ones(n), (np.arange(n), labels)), shape=(n, r)), f


class SmoothPrior:
    """The smoothness prior's precision ``A = G^T G + eps I`` and the dense inverse that the
    reconstruction (hyper-parameters, uncertainty) and the information planner share.

    Up to :data:`DENSE_MAX_STATE` voxels the inverse is ``A^-1`` itself (n_state^2 floats:
    128 MB at 4000 voxels). Above it the covariance computations work in the aggregation
    basis ``P`` (:func:`aggregation_basis`): :attr:`precision` is ``P^T A P``, :attr:`a_inv`
    its inverse, and a beam row ``m`` enters them as ``m P`` (:meth:`reduce`). The estimate
    itself is always solved on every voxel.

    Parameters
    ----------
    world : swarm.world.World
    length_m : float
        Correlation length, metres (:func:`gradient_operator`).
    cube : int or None
        Aggregates of this many voxels a side, whatever the size (None: as above).
    """

    def __init__(self, world, length_m: float, cube: int | None = None):
        self.g, self.a = gradient_operator(world, length_m)
        self.basis: sp.csr_matrix | None = None
        """``P`` (n_state, r), or None when the covariances are kept on every voxel."""
        self.precision = self.a
        """The prior precision the covariances use: ``A``, or ``P^T A P``."""
        self.cube = 1
        """Edge of the aggregates' cubes, voxels (1: every voxel)."""
        if cube or world.n_state > DENSE_MAX_STATE:
            self.basis, self.cube = aggregation_basis(world, DENSE_MAX_STATE, cube)
            self.precision = (self.basis.T @ self.a @ self.basis).tocsc()
        self._inv = None
        self._unresolved = None

    def reduce(self, rows: sp.spmatrix) -> sp.csr_matrix:
        """Rows in the covariances' unknowns: ``rows P`` (K, r), or ``rows`` unchanged."""
        return rows if self.basis is None else (rows @ self.basis).tocsr()

    @property
    def a_inv(self) -> np.ndarray:
        """The inverse of :attr:`precision` (r, r), symmetric, C order, read-only.

        A dense inverse costs seconds (a 3924 x 3924 Cholesky and inverse: 3-6 s on these
        machines) in every process that plans or reports an uncertainty: each study job,
        each allocator start. So it is kept on disk (:func:`prior_cache_dir`), keyed by
        the sha256 of the precision itself, and memory-mapped from there: processes on one
        machine share its pages. A cache that cannot be written is skipped."""
        if self._inv is None:
            a = self.precision
            key = hashlib.sha256(b"".join(np.ascontiguousarray(v).tobytes() for v in (
                a.indptr, a.indices, a.data))).hexdigest()[:24]
            path = prior_cache_dir() / f"a_inv-{a.shape[0]}-{key}.npy"
            try:
                self._inv = np.load(path, mmap_mode="r")
                with contextlib.suppress(OSError):
                    os.utime(path)          # recently used: the last to be evicted
            except (OSError, ValueError):
                cap = cache_cap_bytes()
                self._inv = self._invert()
                _save_quietly(path, self._inv)
                _evict_beyond_cap(path.parent, keep=path, cap_bytes=cap)
        return self._inv

    def _invert(self) -> np.ndarray:
        from scipy.linalg import cho_factor, cho_solve

        n = self.precision.shape[0]
        c = cho_factor(np.asfortranarray(self.precision.toarray()), lower=True, check_finite=False)
        inv = cho_solve(c, np.eye(n), check_finite=False)
        return np.ascontiguousarray(0.5 * (inv + inv.T))

    PROBES = 64
    """Random probes of :meth:`unresolved_variance`."""

    def unresolved_variance(self) -> np.ndarray:
        """The prior variance the aggregation basis leaves out, per voxel (n_state,):
        ``diag(A^-1 - P (P^T A P)^-1 P^T)`` (zeros without a basis).

        That difference is the covariance of the field's detail within the aggregates, and
        is short-ranged, so a diagonal estimator from :attr:`PROBES` random sign vectors
        (Bekas, Kokiopoulou & Saad, Appl. Numer. Math. 57, 2007) is accurate enough to add
        to a standard deviation; ``A^-1`` is applied through a sparse LU factor (3 s at
        32 000 voxels)."""
        if self.basis is None:
            return np.zeros(self.a.shape[0])
        if self._unresolved is None:
            from scipy.sparse.linalg import splu

            z = np.random.default_rng(0).choice([-1.0, 1.0], size=(self.a.shape[0], self.PROBES))
            fine = splu(self.a.tocsc(), permc_spec="MMD_AT_PLUS_A").solve(z)
            coarse = self.basis @ (np.asarray(self.a_inv) @ (self.basis.T @ z))
            self._unresolved = np.maximum(np.mean(z * (fine - coarse), axis=1), 0.0)
        return self._unresolved


def prior_cache_dir() -> Path:
    """Where dense prior inverses are kept: ``$PLUME_SWARM_CACHE``, else
    ``$XDG_CACHE_HOME/plume-swarm``, else ``~/.cache/plume-swarm`` (about 120 MB per map
    and correlation length at 1 m voxels; delete it at will)."""
    if os.environ.get("PLUME_SWARM_CACHE"):
        return Path(os.environ["PLUME_SWARM_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "plume-swarm"


CACHE_CAP_GB = 4.0
"""Default size of the prior cache (``$PLUME_SWARM_CACHE_GB`` overrides): about 33 maps at
1 m voxels. A held-out study over many maps would otherwise fill the disk at 120 MB a map."""


def cache_cap_bytes() -> float:
    """The prior cache's size limit, bytes: ``$PLUME_SWARM_CACHE_GB`` (GB), else
    :data:`CACHE_CAP_GB`."""
    raw = os.environ.get("PLUME_SWARM_CACHE_GB", "")
    try:
        cap = float(raw) if raw else CACHE_CAP_GB
    except ValueError:
        cap = math.nan
    if not cap >= 0:
        raise InputError(f"PLUME_SWARM_CACHE_GB={raw!r}, expected a size in GB of at least 0, e.g. 4")
    return cap * 1e9


def _evict_beyond_cap(cache: Path, keep: Path, cap_bytes: float) -> None:
    """Delete the least recently used prior inverses of ``cache`` until it holds at most
    ``cap_bytes``; never ``keep``, the one just written. A process that has a deleted file
    memory-mapped keeps reading it (POSIX)."""
    files = []
    for f in cache.glob("a_inv-*.npy"):
        with contextlib.suppress(OSError):
            st = f.stat()
            files.append((st.st_mtime, st.st_size, f))
    total = sum(size for _, size, _ in files)
    for _, size, f in sorted(files, key=lambda t: t[0]):
        if total <= cap_bytes:
            break
        if f != keep:
            with contextlib.suppress(OSError):
                f.unlink()
                total -= size


def _save_quietly(path: Path, array: np.ndarray) -> None:
    """Write ``array`` to ``path`` atomically (a reader sees the whole file or none);
    give up silently if the cache is not writable."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            np.save(f, array)
        os.replace(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink()


def posterior_covariance(prior: SmoothPrior, md: sp.csr_matrix, d: np.ndarray, lam: float,
                         sigma: float, out: np.ndarray | None = None) -> np.ndarray:
    """Posterior covariance of the amplitude-weighted linear-Gaussian model (n, n), ppm^2.

    ``x = D u``, ``u ~ N(0, A^-1 / lambda)``, ``y = M x + e``, ``e ~ N(0, sigma^2 I)``:
    ``Sigma = D (lambda A + D M^T M D / sigma^2)^-1 D``. With few beams (``m <= n / 2``) it
    is computed in beam space, ``D (A^-1 - W^T W) D / lambda`` with ``W = L^-1 M D A^-1``
    and ``L L^T = lambda sigma^2 I + M D A^-1 D M^T`` (Woodbury), whose cost grows with
    ``m``; with more (sweeps give tens of thousands), in state space from one Cholesky
    factor of the ``n x n`` precision, whose cost does not.

    Parameters
    ----------
    prior : SmoothPrior
    md : (m, r) sparse
        The measurement rows times ``D`` (``M D``), m, in the prior's unknowns
        (:meth:`SmoothPrior.reduce`: ``M D P`` with an aggregation basis).
    d : (r,) float
        The amplitude weights ``D``, ppm.
    lam, sigma : float
        Prior weight, and the noise level, ppm·m.
    out : (n, n) float, C order, or None
        A matrix to overwrite with the result where the beam-space form is used (a caller
        that rebuilds often keeps one: a fresh 128 MB matrix costs its page faults).
    """
    n = md.shape[1]
    if md.shape[0] <= n // 2:
        try:
            return _posterior_beam_space(prior, md, d, lam, sigma, out)
        except np.linalg.LinAlgError:
            pass  # rows so alike that lambda sigma^2 cannot lift them: state space always can
    return _posterior_state_space(prior, md, d, lam, sigma)


def _posterior_state_space(prior, md, d, lam, sigma) -> np.ndarray:
    from scipy.linalg.lapack import dpotrf, dpotri

    h = np.asarray((md.T @ md).toarray()) / sigma ** 2
    h += lam * prior.precision.toarray()
    c, info = dpotrf(h, lower=0, clean=0)
    if info != 0:
        # readings far above the prior's scale (lambda tiny: readings that only graze a
        # plume's edge, sigma a thousandth of them) leave the precision singular in floating
        # point; a ridge of 1e-12 of its largest diagonal, far below any reading's weight,
        # makes it factor without changing the posterior where the data speak
        h[np.diag_indices_from(h)] += 1e-12 * float(np.max(np.diag(h)))
        c, info = dpotrf(h, lower=0, clean=0)
    if info == 0:
        cov, info = dpotri(c, lower=0)
    if info != 0:
        raise np.linalg.LinAlgError(f"posterior precision not positive definite (LAPACK info {info})")
    _mirror_lower(cov.T)   # LAPACK's upper triangle, mirrored down
    cov = cov.T            # C order, as from beam space (the planner reads and updates rows); symmetric
    cov *= d[:, None]
    cov *= d[None, :]
    return cov


def _mirror_lower(c: np.ndarray, block: int = 256) -> None:
    """Copy the lower triangle of the square ``c`` onto its upper one, in place, a block
    of rows at a time (0.05 s at n = 4000; numpy's triu and fancy indexing took 0.36 s)."""
    n = len(c)
    for i in range(0, n, block):
        j = min(i + block, n)
        diag = c[i:j, i:j]
        diag[...] = np.tril(diag) + np.tril(diag, -1).T
        c[i:j, j:] = c[j:, i:j].T


def _posterior_beam_space(prior, md, d, lam, sigma, out=None) -> np.ndarray:
    a_inv = prior.a_inv
    if out is not None and out.shape == a_inv.shape and out.dtype == np.float64 and out.flags.c_contiguous:
        cov = out
        np.copyto(cov, a_inv)
    else:
        cov = np.array(a_inv)
    if md.shape[0]:
        from scipy.linalg import solve_triangular

        y = np.asarray(md @ a_inv)                            # (m, n) = M D A^-1
        k = lam * sigma ** 2 * np.eye(md.shape[0]) + np.asarray(md @ y.T)
        from scipy.linalg.blas import dsyrk

        c = np.linalg.cholesky(k)   # numpy's: scipy's is slow on C-order input
        w = solve_triangular(c, y, lower=True, check_finite=False)
        # cov -= w^T w, one triangle (BLAS syrk: 0.63 s against gemm's 0.97 s at n = 4000,
        # m = 1600, one thread); cov's C-order buffer is its Fortran-order transpose, whose
        # upper triangle syrk writes: cov's lower one, mirrored up
        dsyrk(-1.0, w.T, beta=1.0, c=cov.T, trans=0, lower=0, overwrite_c=1)
        _mirror_lower(cov)
    cov *= d[:, None] / lam
    cov *= d[None, :]
    return cov


_PRIORS: dict = {}
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3


def keep_freed_memory() -> None:
    """Let this process reuse the memory of freed large arrays instead of returning it to
    the system (glibc ``mallopt``; elsewhere nothing happens).

    The smooth estimate and the planner allocate and free dense n x n matrices (128 MB at
    n = 3924) at every rebuild. glibc maps each one afresh and unmaps it when freed, and
    on these virtual machines touching fresh pages costs about 10 us per 4 kB page, 0.3 s
    per matrix: with the memory kept, an 8-minute sweep mission took 16.0 s instead of
    18.5 s (median of 3; system time 0.8 s instead of 2.6). The process keeps its peak
    size until it exits."""
    import ctypes
    import ctypes.util

    with contextlib.suppress(OSError, AttributeError, TypeError):
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        if not getattr(libc, "gnu_get_libc_version", None):
            return
        libc.mallopt(_M_MMAP_THRESHOLD, 2 ** 31 - 1)
        libc.mallopt(_M_TRIM_THRESHOLD, 2 ** 31 - 1)


def smooth_prior(world, length_m: float, cube: int | None = None) -> SmoothPrior:
    """The one :class:`SmoothPrior` of a world's state space, correlation length and
    aggregates, shared by the reconstruction and the planners (its dense inverse is
    computed once)."""
    key = (world.shape, world.voxel_m, world.voxel_of_state.tobytes(), float(length_m))
    prior = _PRIORS.get((key, cube))
    if prior is None:
        keep_freed_memory()
        for old in [k for k in _PRIORS if k[0] != key]:
            del _PRIORS[old]  # one mission's world at a time: keep memory bounded
        prior = _PRIORS[(key, cube)] = SmoothPrior(world, length_m, cube)
    return prior


def nonneg_quadratic(matvec, b: np.ndarray, x0: np.ndarray, diag: np.ndarray,
                     rtol: float = 1e-10, max_iter: int = 500) -> tuple[np.ndarray, int]:
    """Minimise ``1/2 x^T H x - b^T x`` subject to ``x >= 0`` (H symmetric positive definite).

    Projected Newton-CG: on the face of the variables that are free (positive, or at zero
    with a gradient that pushes them up), preconditioned conjugate gradients give a
    Newton step; a projected backtracking search along it keeps ``x >= 0`` and lets
    variables join or leave the bound (Bertsekas, SIAM J. Control Optim. 20, 1982; More &
    Toraldo, SIAM J. Optim. 1, 1991). Warm starts from the last estimate cost a few steps.

    Parameters
    ----------
    matvec : callable (n,) -> (n,)
        ``x -> H x``.
    b : (n,) float
    x0 : (n,) float
        Start (projected onto ``x >= 0``).
    diag : (n,) float
        Diagonal of H, the Jacobi preconditioner.
    rtol : float
        Stop when the projected gradient is below ``rtol * ||b||``.

    Returns
    -------
    x : (n,) float
    iterations : int
        Matrix-vector products used.
    """
    x = np.maximum(x0, 0.0)
    hx = matvec(x)
    g = hx - b
    f = 0.5 * x @ hx - b @ x
    tol = rtol * max(np.linalg.norm(b), 1e-300)
    inv_d = 1.0 / diag
    products = 1
    for _ in range(max_iter):
        free = (x > 0) | (g < 0)
        pg = np.where(free, g, 0.0)
        pg_norm = np.linalg.norm(pg)
        if pg_norm <= tol:
            break
        # CG on the free face for H_FF p = -g_F, to a loose relative accuracy
        p = np.zeros_like(x)
        r = -pg
        z = inv_d * r
        d = z.copy()
        rz = r @ z
        # forcing term (Eisenstat & Walker, SIAM J. Sci. Comput. 17, 1996), but never
        # tighter than half the final tolerance: the new gradient is about -r, so a
        # tighter inner solve only buys accuracy the stopping test does not ask for (it
        # cost a third of all products, 100-200 CG steps in each solve's last iteration)
        cg_tol = max(min(0.1, np.sqrt(pg_norm / max(np.linalg.norm(b), 1e-300))) * pg_norm, 0.5 * tol)
        for _ in range(200):
            hd = np.where(free, matvec(d), 0.0)
            products += 1
            dhd = d @ hd
            if dhd <= 0:
                break
            alpha = rz / dhd
            p += alpha * d
            r -= alpha * hd
            if np.linalg.norm(r) <= cg_tol:
                break
            z = inv_d * r
            rz_new = r @ z
            d = z + (rz_new / rz) * d
            rz = rz_new
        if not p.any():
            p = -pg
        step = 1.0
        while True:
            xn = np.maximum(x + step * p, 0.0)
            hxn = matvec(xn)
            products += 1
            fn = 0.5 * xn @ hxn - b @ xn
            if fn <= f + 1e-4 * (g @ (xn - x)) or step < 1e-12:
                break
            step *= 0.5
        x, hx, f = xn, hxn, fn
        g = hx - b
    return x, products


def _neg_log_evidence(noise_var, p, s: np.ndarray, z2: np.ndarray) -> np.ndarray:
    """``sum log(noise_var + s_i p) + sum z_i^2 / (noise_var + s_i p)``: twice the negative
    log marginal likelihood, up to a constant, of readings whose prior covariance in beam
    space has eigenvalues ``s`` (m,) and projections ``z2`` (m,), at prior variance scale
    ``p`` (1 / lambda) and noise variance ``noise_var``; those two broadcast against each
    other, and the result has their shape."""
    k = np.asarray(noise_var)[..., None] + s * np.asarray(p)[..., None]
    return np.sum(np.log(k), axis=-1) + np.sum(z2 / k, axis=-1)


class SmoothReconstruction:
    """Non-negative estimate under a smoothness (Gaussian Markov random field) prior.

    Minimises ``||M x - y||^2 / sigma^2 + lambda (||G D^-1 x||^2 + eps ||D^-1 x||^2)``
    subject to ``x >= 0``, with ``G`` the differences between neighbouring free voxels
    (:func:`gradient_operator`). This is the smoothness prior of open-path optical remote
    sensing tomography (Drescher, Gadgil, Price & Nazaroff, Atmos. Environ. 30, 1996;
    Price, Fischer, Gadgil & Sextro, Atmos. Environ. 35, 2001) with non-negativity
    (Casaballe et al., Earth and Space Science 4, 2017).

    ``D`` is the identity for ``weighted=False``. With ``weighted=True``, and once the
    first pass finds gas (:attr:`detected`), the estimate is computed twice: first with
    ``D = I``, then with the prior scaled by that first estimate,
    ``D = diag(x1_+ + 0.05 max x1)``, so that the prior expects gas where the data put it
    and little elsewhere (a two-pass amplitude-weighted prior; see docs/results.md).

    ``lambda`` is chosen from the data by maximum marginal likelihood (type-II maximum likelihood, empirical Bayes) of the
    linear-Gaussian model ``y = M x + e``, ``x ~ N(0, D A^-1 D / lambda)``,
    ``e ~ N(0, sigma^2 I)``, evaluated in beam space from one eigendecomposition. ``sigma``
    is the sensor's noise and a model error (:attr:`NOISE_FLOOR`) unless the readings
    disagree with each other by more: where the marginal likelihood still rises with the
    noise variance at that level, sigma is chosen with lambda by the same likelihood, never
    below it (:meth:`_marginal_ml_noise`). They are re-chosen each time the number of beams
    has grown by a quarter (on at most ``ml_beams`` beams, a random subset beyond that).

    Parameters
    ----------
    world : swarm.world.World
    noise_std : float
        Sensor noise, concentration x m (0: none given); the model error of
        :attr:`NOISE_FLOOR` is added to it.
    length_m : float
        Prior correlation length, metres (:func:`gradient_operator`).
    weighted : bool
    rtol : float
        Solver tolerance on the projected gradient.
    """

    DETECT = 3.0
    """A fitted reading above this many sigma is gas; the first pass decides."""
    FLOOR = 0.05
    """Amplitude weights' floor, as a fraction of the first estimate's maximum."""
    NOISE_FLOOR = 0.01
    """The model error added to the sensor noise, as a fraction of the RMS reading: even a
    noise-free simulated reading differs from the reconstruction's voxel model, and a real
    TDLAS is specified to a few per cent (docs/method.md §1, ±10 %) of what it reads, the
    ambient background included. So the RMS is of the instrument's readings (the
    background included), or of the background-free values if those are larger: before
    the plume is found, the columns of its far tails (thousandths of a ppm·m) are model
    error, not gas to fit (fitting them cost a third of a mission's CPU)."""

    def __init__(self, world, noise_std: float = 0.0, length_m: float = 4.0,
                 weighted: bool = True, rtol: float = 1e-6, ml_beams: int = 600,
                 seed: int = 0):
        self.world = world
        self.n_state = world.n_state
        self.noise_std = float(noise_std)
        self.weighted = bool(weighted)
        self.rtol, self.ml_beams = rtol, ml_beams
        self.prior = smooth_prior(world, length_m)
        self.a = self.prior.a
        self._empty_rows()
        self._rng = np.random.default_rng(seed)
        # per pass (0: unweighted, 1: weighted): warm start, hyper-parameters, beams when chosen
        self._u = [np.zeros(self.n_state), np.zeros(self.n_state)]
        self._hyper: list[tuple[float, float] | None] = [None, None]
        self._hyper_beams = [0, 0]
        self.weights = np.ones(self.n_state)
        """``D`` of the pass that gave the estimate (n_state,): ones unless weighted."""
        self.detected = False
        """Whether the first pass explains some reading with more than ``DETECT`` sigma:
        gas, not noise. Without it the estimate stays unweighted (weights from noise
        would steer the prior to noise) and the planner explores (swarm.plan.info)."""
        self._used = 0

    # the growing system: the same row buffers as Reconstruction
    _empty_rows = Reconstruction._empty_rows
    n_beams = Reconstruction.n_beams
    add = Reconstruction.add
    matrix = Reconstruction.matrix
    values = Reconstruction.values
    set_values = Reconstruction.set_values

    @property
    def lam(self) -> float:
        """The prior weight lambda of the pass that gave the estimate."""
        h = self._hyper[self._used]
        return h[0] if h else float("nan")

    @property
    def sigma(self) -> float:
        """The noise level sigma of the pass that gave the estimate, concentration x m."""
        h = self._hyper[self._used]
        return h[1] if h else float("nan")

    def solve(self) -> np.ndarray:
        """Update and return the estimate (n_state,), warm-started from the last one."""
        if not self._dirty:
            return self.x
        m, y = self.matrix(), self.values()
        x = self._pass(0, m, y, np.ones(self.n_state))
        h = self._hyper[0]
        self.detected = h is not None and float(np.max(m @ x)) > self.DETECT * h[1]
        self._used = 0
        self.weights = np.ones(self.n_state)
        if self.weighted and self.detected:
            d = np.maximum(x, 0.0) + self.FLOOR * float(x.max())
            self.weights = d
            x = self._pass(1, m, y, d)
            self._used = 1
        self.x = x
        self._dirty = False
        return self.x

    def _pass(self, k: int, m: sp.csr_matrix, y: np.ndarray, d: np.ndarray) -> np.ndarray:
        md = m @ sp.diags(d)
        if not np.any(y):
            return np.zeros(self.n_state)   # no gas seen yet: nothing to choose lambda from
        if self._hyper[k] is None or self.n_beams >= 1.25 * self._hyper_beams[k]:
            self._hyper[k] = self._marginal_ml(md, y)
            self._hyper_beams[k] = self.n_beams
        lam, sigma = self._hyper[k]
        tau = lam * sigma ** 2
        a = self.a
        mdt = md.T.tocsr()

        def matvec(u):
            return mdt @ (md @ u) + tau * (a @ u)

        diag = np.asarray(md.multiply(md).sum(axis=0)).ravel() + tau * a.diagonal()
        u, products = nonneg_quadratic(matvec, mdt @ y, self._u[k], diag, self.rtol)
        self._u[k] = u
        self.iterations += products
        return d * u

    def _marginal_ml(self, md: sp.csr_matrix, y: np.ndarray) -> tuple[float, float]:
        """(lambda, sigma) maximising the marginal likelihood of ``y`` (beam space).

        With ``S = M D A^-1 D M^T = U diag(s) U^T`` and ``z = U^T y``, the negative log
        evidence is ``sum log(sigma^2 + s_i / lambda) + sum z_i^2 / (sigma^2 + s_i/lambda)``.
        sigma combines the sensor noise and a model error of :attr:`NOISE_FLOOR` of the
        RMS reading, in quadrature; it rises above that only where the evidence's derivative
        in ``sigma^2`` is negative there (Karush-Kuhn-Tucker: otherwise the floor is the
        constrained optimum, and lambda is the 1-D search's).
        """
        n = md.shape[0]
        if n > self.ml_beams:
            pick = np.sort(self._rng.choice(n, self.ml_beams, replace=False))
            md, y = md[pick], y[pick]
        md = self.prior.reduce(md)
        s, u = np.linalg.eigh((md @ self.prior.a_inv) @ md.T)
        s = np.maximum(s, 0.0)
        z2 = (u.T @ y) ** 2
        rms = float(np.sqrt(np.mean(y ** 2))) or 1.0
        reading_rms = float(np.sqrt(self._reading_sq / max(self.n_beams, 1)))
        top = max(float(s.max()), 1e-300)
        var = self.noise_std ** 2 + (self.NOISE_FLOOR * max(reading_rms, rms)) ** 2
        from scipy.optimize import minimize_scalar

        def nll(log_p):                   # p = 1 / lambda
            return _neg_log_evidence(var, np.exp(np.atleast_1d(log_p)), s, z2)

        grid = np.log(rms ** 2 / top) + np.linspace(-9, 9, 181) * np.log(10.0)  # s p ~ y^2
        i = int(np.argmin(nll(grid)))
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
        best = minimize_scalar(lambda t: float(nll(t)[0]), bounds=(lo, hi), method="bounded",
                               options={"xatol": 1e-8})
        k = var + s * np.exp(best.x)
        if float(np.sum(1.0 / k) - np.sum(z2 / k ** 2)) >= 0.0:
            return float(np.exp(-best.x)), float(np.sqrt(var))
        return self._marginal_ml_noise(s, z2, var, grid)

    def _marginal_ml_noise(self, s: np.ndarray, z2: np.ndarray, floor: float,
                           grid: np.ndarray) -> tuple[float, float]:
        """(lambda, sigma) when the evidence rises with the noise variance above ``floor``:
        both by maximum marginal likelihood, sigma^2 >= floor. The readings disagree with
        the model by more than the sensor's noise (poses off by metres, a plume that moved
        between readings of one line): fitting them to the floor's noise would fit the
        disagreement. Both weights of the evidence framework (MacKay, Neural Computation 4,
        1992: alpha and beta); a grid of sigma^2 / floor (0 to 12 decades, quarter decades)
        by ``grid`` in p = 1 / lambda, then L-BFGS-B from the grid's best."""
        from scipy.optimize import minimize

        def nll(t):                       # t = (log p, log sigma^2 / floor)
            return float(_neg_log_evidence(floor * np.exp(t[1]), np.exp(t[0]), s, z2))

        noise = np.linspace(0.0, 12.0, 49) * np.log(10.0)
        table = _neg_log_evidence((floor * np.exp(noise))[:, None], np.exp(grid)[None, :], s, z2)
        j, i = np.unravel_index(int(np.argmin(table)), table.shape)
        best = minimize(nll, np.array([grid[i], noise[j]]), method="L-BFGS-B",
                        bounds=[(grid[0], grid[-1]), (0.0, noise[-1])])
        return float(np.exp(-best.x[0])), float(np.sqrt(floor * np.exp(best.x[1])))

    def std(self) -> np.ndarray:
        """Posterior standard deviation of every voxel (n_state,), concentration.

        The linear-Gaussian posterior at the chosen (lambda, sigma), with precision
        ``D^-1 (lambda A + D M^T M D / sigma^2) D^-1``: its diagonal computed in beam space,
        ``diag(P) - rowsum((P M^T) K^-1 ⊙ (P M^T))`` with ``P = D A^-1 D / lambda`` and
        ``K = sigma^2 I + M P M^T``. Non-negativity is left out of it. With an aggregation
        basis (:class:`SmoothPrior`), the posterior of the aggregates plus the prior
        variance within them that the basis leaves out (:meth:`_std_basis`).
        """
        self.solve()
        k, d = self._used, self.weights
        if self._hyper[k] is None:
            return np.full(self.n_state, np.nan)
        lam, sigma = self._hyper[k]
        md = self.matrix() @ sp.diags(d)
        if self.prior.basis is not None:
            return self._std_basis(md, d, lam, sigma)
        if md.shape[0] <= self.n_state // 2:
            try:
                return self._std_beam_space(md, d, lam, sigma)
            except np.linalg.LinAlgError:
                pass  # as in posterior_covariance
        return np.sqrt(np.maximum(np.diag(_posterior_state_space(self.prior, md, d, lam, sigma)), 0.0))

    def _std_beam_space(self, md, d, lam, sigma) -> np.ndarray:
        ya = (md @ self.prior.a_inv).T / lam                   # (n, m): A^-1 D M^T / lambda
        kmat = sigma ** 2 * np.eye(md.shape[0]) + md @ ya
        from scipy.linalg import cho_solve

        sol = cho_solve((np.linalg.cholesky(kmat), True), ya.T, check_finite=False)
        var = np.diag(self.prior.a_inv) / lam - np.einsum("ij,ji->i", ya, sol)
        return d * np.sqrt(np.maximum(var, 0.0))

    def _std_basis(self, md, d, lam, sigma) -> np.ndarray:
        """Posterior std with an aggregation basis ``P``: the variance of each voxel's
        aggregate under the posterior of the aggregates (:func:`posterior_covariance` on
        ``M D P``), plus the prior's variance within the aggregates
        (:meth:`SmoothPrior.unresolved_variance`), reduced by the voxel's own readings as if
        each voxel's detail were independent (a diagonal approximation: at 32 000 voxels an
        exact diagonal needs an 8 GB matrix or a sparse solve per voxel)."""
        prior = self.prior
        r = prior.basis.shape[1]
        cov = posterior_covariance(prior, prior.reduce(md), np.ones(r), lam, sigma)
        detail = prior.unresolved_variance() / lam
        seen = np.asarray(md.multiply(md).sum(axis=0)).ravel() / sigma ** 2
        var = np.diag(cov)[prior.basis.indices] + detail / (1.0 + detail * seen)
        return d * np.sqrt(np.maximum(var, 0.0))
