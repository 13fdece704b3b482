"""Beams: voxel traversal, line of sight, sparse measurement rows.

A beam runs from the rover's TDLAS (UGV pose) to the drone's reflector (UAV pose). Its
measurement row holds, for every state voxel it crosses, the length attributed to that
voxel: ``y = row @ x`` (Beer-Lambert line integral, docs/method.md §3).

Two traversals:

* ``bresenham`` (the thesis' model): the 3-D Bresenham line between the two voxel indices
  (one voxel per step along the driving axis), each voxel weighted
  ``l_cross = beam length / number of voxels``.
* ``exact``: every voxel the segment really crosses with its chord length
  (Amanatides & Woo's parametrisation: the crossings ``tMax + k*tDelta`` of the x, y and z
  voxel planes; here merged by sorting for a whole batch at once instead of stepped).

A beam that crosses an occupied voxel has no line of sight and is invalid; so is one longer
than the sensor range.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from swarm.sensors import MAX_PATH
from swarm.world import World

# scipy.sparse is imported where it is used: every agent process imports this module, and a
# vehicle agent never needs scipy (nor a sensor without a simulated instrument); keeping it
# out holds such a process under 80 MB (docs/benchmarks.md, agent processes)
if TYPE_CHECKING:
    import scipy.sparse as sp

TRAVERSALS = ("bresenham", "exact")
_CHUNK = 8192
_MIN_CHORD_M = 1e-9


@dataclass(frozen=True)
class BeamRows:
    """A batch of beams as sparse measurement rows.

    Attributes
    ----------
    rows : (B, n_state) scipy.sparse.csr_matrix
        Length (m) per crossed state voxel; empty for invalid beams.
    valid : (B,) bool
        Line of sight and within range.
    n_voxels : (B,) int
        Voxels crossed (including occupied ones for invalid beams).
    length_m : (B,) float
        Beam length, metres.
    """

    rows: sp.csr_matrix
    valid: np.ndarray
    n_voxels: np.ndarray
    length_m: np.ndarray

    def mean(self) -> "BeamRows":
        """The batch as one beam that averages them (a reading that is the mean of readings
        along each): the mean row and length, valid only if every beam is; n_voxels the
        voxels any of them crosses."""
        import scipy.sparse as sp

        valid = bool(self.valid.all())
        n = self.rows.shape[1]
        if valid:
            # each voxel's lengths summed in row order from 0, as scipy's mean of the rows
            # (scaled, then summed down the columns) does, without a dense row per reading
            cols, at = np.unique(self.rows.indices, return_inverse=True)
            sums = np.bincount(at.ravel(), self.rows.data * (1.0 / self.rows.shape[0]), len(cols))
            row = sp.csr_matrix((sums, cols, np.array([0, len(cols)])), shape=(1, n))
        else:
            row = sp.csr_matrix((1, n))
        crossed = row.nnz if valid else int(self.n_voxels.max())
        return BeamRows(row, np.array([valid]), np.array([crossed]), np.array([float(self.length_m.mean())]))


def bresenham_voxels(a_ijk: np.ndarray, b_ijk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """3-D Bresenham lines between voxel indices, vectorised over a batch.

    Parameters
    ----------
    a_ijk, b_ijk : (B, 3) int
        Start and end voxel indices.

    Returns
    -------
    voxels : (B, K, 3) int
        Voxel indices along each line, padded after the end with the end voxel.
    mask : (B, K) bool
        True for real entries; line ``i`` has ``max|b-a| + 1`` of them.

    Notes
    -----
    Equivalent to the integer error-accumulator form (Bresenham 1965, extended to 3-D):
    along the driving axis with ``N = max|d|`` steps, the other axes move
    ``sign(d) * floor((2 k |d| + N) / (2 N))`` after step ``k`` (ties round away from
    the start, as the accumulator's ``err >= 0`` test does).

    References
    ----------
    J. E. Bresenham, "Algorithm for computer control of a digital plotter",
    IBM Systems Journal 4(1), 1965.
    """
    a = np.asarray(a_ijk, dtype=np.int64).reshape(-1, 3)
    b = np.asarray(b_ijk, dtype=np.int64).reshape(-1, 3)
    d = b - a
    ad = np.abs(d)
    steps = ad.max(axis=1)
    k = np.arange(int(steps.max(initial=0)) + 1)
    mask = k[None, :] <= steps[:, None]
    kk = np.minimum(k[None, :], steps[:, None])
    n = np.maximum(steps, 1)[:, None, None]
    offs = (2 * kk[:, :, None] * ad[:, None, :] + n) // (2 * n)
    offs = np.where(steps[:, None, None] == 0, 0, offs)
    voxels = a[:, None, :] + np.sign(d)[:, None, :] * offs
    return voxels, mask


def exact_segments(p0_m: np.ndarray, p1_m: np.ndarray, shape: tuple[int, int, int],
                   voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact voxel traversal with chord lengths, vectorised over a batch.

    Parameters
    ----------
    p0_m, p1_m : (B, 3) float
        Segment ends in the mission frame, metres, inside the grid.
    shape : (nz, ny, nx)
        Grid size in voxels.
    voxel_m : float
        Voxel edge, metres.

    Returns
    -------
    voxels : (B, K, 3) int
        Crossed voxel indices in order from ``p0``; padding entries are 0.
    chord_m : (B, K) float
        Length of the segment inside each voxel, metres; 0 on padding.

    References
    ----------
    J. Amanatides and A. Woo, "A fast voxel traversal algorithm for ray tracing",
    Eurographics 1987.
    """
    p0 = np.asarray(p0_m, dtype=np.float64).reshape(-1, 3)
    p1 = np.asarray(p1_m, dtype=np.float64).reshape(-1, 3)
    ray, voxels, chord = _exact_kept(p0, p1, shape, voxel_m)
    counts = np.bincount(ray, minlength=len(p0))
    at = np.arange(len(ray)) - np.repeat(np.cumsum(counts) - counts, counts)
    width = max(int(counts.max(initial=0)), 1)
    out_v = np.zeros((len(p0), width, 3), np.int64)
    out_c = np.zeros((len(p0), width))
    out_v[ray, at] = voxels
    out_c[ray, at] = chord
    return out_v, out_c


def _exact_kept(p0: np.ndarray, p1: np.ndarray, shape, voxel_m: float):
    """:func:`exact_segments` as flat arrays: for every crossed voxel, in ray order and
    along each ray from ``p0``, its ray's index (N,), its voxel (N, 3) and its chord (N,), m.
    The midpoints are computed only for the segments kept (half the work of the padded form)."""
    nz, ny, nx = shape
    upper = np.array([nx, ny, nz]) - 1
    d = p1 - p0
    length = np.linalg.norm(d, axis=1)
    ts = [np.zeros((len(p0), 1)), np.ones((len(p0), 1))]
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis, n in enumerate((nx, ny, nz)):
            planes = np.arange(n + 1) * voxel_m
            t = (planes[None, :] - p0[:, axis:axis + 1]) / d[:, axis:axis + 1]
            ts.append(np.where((t > 0) & (t < 1), t, 1.0))
    t = np.sort(np.concatenate(ts, axis=1), axis=1)
    chord = np.diff(t, axis=1) * length[:, None]
    ray, k = np.nonzero(chord > _MIN_CHORD_M)
    mid = 0.5 * (t[ray, k + 1] + t[ray, k])
    pts = p0[ray] + mid[:, None] * d[ray]
    voxels = np.clip(np.floor(pts / voxel_m).astype(np.int64), 0, upper)
    return ray, voxels, chord[ray, k]


def beam_rows(world: World, ugv_m: np.ndarray, uav_m: np.ndarray, traversal: str = "bresenham",
              max_range_m: float = 100.0) -> BeamRows:
    """Measurement rows of a batch of beams, with line of sight and range checks.

    Parameters
    ----------
    world : World
    ugv_m, uav_m : (B, 3) float
        Beam ends (sensor on the rover, reflector on the drone), mission frame, metres.
    traversal : {"bresenham", "exact"}
    max_range_m : float
        Sensor range; longer beams are invalid.

    Returns
    -------
    BeamRows
    """
    ugv = np.asarray(ugv_m, dtype=np.float64).reshape(-1, 3)
    uav = np.asarray(uav_m, dtype=np.float64).reshape(-1, 3)
    if traversal not in TRAVERSALS:
        raise ValueError(f"traversal {traversal!r}, expected one of {TRAVERSALS}")
    if len(ugv) <= _CHUNK:
        return BeamRows(*_rows_chunk(world, ugv, uav, traversal, max_range_m))
    import scipy.sparse as sp

    parts = [_rows_chunk(world, ugv[i:i + _CHUNK], uav[i:i + _CHUNK], traversal, max_range_m)
             for i in range(0, len(ugv), _CHUNK)]
    rows = sp.vstack([p[0] for p in parts], format="csr")
    cat = [np.concatenate([p[k] for p in parts]) for k in (1, 2, 3)]
    return BeamRows(rows, cat[0], cat[1], cat[2])


def beam_columns(world: World, ugv_m, uav_m, x, traversal: str = "bresenham",
                 max_range_m: float = 100.0) -> BeamColumns:
    """The columns of ``x`` along a batch of beams: the values ``beam_rows(...).rows @ x``
    gives, to the bit, without scipy (a simulated sensor agent measures with it, in a
    process that otherwise needs no scipy).

    Parameters
    ----------
    world : World
    ugv_m, uav_m : (B, 3) or (3,) float
        The beams' ends, mission frame, metres.
    x : (n_state,) float
        A field on the state voxels (the true plume, for a simulated sensor).
    traversal, max_range_m : as :func:`beam_rows`

    Returns
    -------
    BeamColumns
        ``column`` (B,): per beam, the sum over its crossed voxels of (length in the voxel x
        value), in voxel order and accumulated one product at a time as scipy's CSR product
        does (0 for an invalid beam, as its empty row gives); ``valid`` and ``length_m`` as
        :func:`beam_rows`.
    """
    ugv = np.asarray(ugv_m, dtype=np.float64).reshape(-1, 3)
    uav = np.asarray(uav_m, dtype=np.float64).reshape(-1, 3)
    weight, cols, indptr, valid, _, length = _entries(world, ugv, uav, traversal, max_range_m)
    w, c, ptr = weight.tolist(), cols.tolist(), indptr.tolist()
    column = np.zeros(len(ugv))
    for i in range(len(ugv)):
        total = 0.0
        for k in range(ptr[i], ptr[i + 1]):
            total += w[k] * float(x[c[k]])
        column[i] = total
    return BeamColumns(column, valid, length)


@dataclass(frozen=True)
class BeamColumns:
    """A batch of beams' columns of a field (:func:`beam_columns`)."""

    column: np.ndarray
    valid: np.ndarray
    length_m: np.ndarray


def _rows_chunk(world, ugv, uav, traversal, max_range_m):
    import scipy.sparse as sp

    weight, cols, indptr, valid, n_vox, length = _entries(world, ugv, uav, traversal, max_range_m)
    rows = sp.csr_matrix((weight, cols, indptr), shape=(len(ugv), world.n_state))
    return rows, valid, n_vox, length


_RECENT_BEAMS = 8
"""Batches of at most ``MAX_PATH`` beams (a sweep reading's device readings) whose entries
:func:`_entries` keeps, the last few: a simulated sensor's reading and the mission core's
row of it are the same beams, traversed one right after the other."""
_recent: dict = {}


def _entries(world, ugv, uav, traversal, max_range_m):
    """The CSR arrays (lengths, state columns, row pointers) of a batch of beams, and
    their validity, voxel counts and lengths (copies: callers may own them)."""
    if len(ugv) > MAX_PATH:
        return _traverse(world, ugv, uav, traversal, max_range_m)
    key = (traversal, float(max_range_m), ugv.tobytes(), uav.tobytes())
    hit = _recent.get(key)
    if hit is None or hit[0] is not world:
        if len(_recent) >= _RECENT_BEAMS:
            _recent.clear()
        hit = _recent[key] = (world, _traverse(world, ugv, uav, traversal, max_range_m))
    return tuple(a.copy() for a in hit[1])


def _traverse(world, ugv, uav, traversal, max_range_m):
    length = np.linalg.norm(uav - ugv, axis=1)
    if traversal == "bresenham":
        voxels, mask = bresenham_voxels(world.voxel_of(ugv), world.voxel_of(uav))
        ray, k = np.nonzero(mask)
        voxels = voxels[ray, k]
        n_vox = mask.sum(axis=1)
        weight = (length / n_vox)[ray]
    else:
        ray, voxels, weight = _exact_kept(ugv, uav, world.shape, world.voxel_m)
        n_vox = np.bincount(ray, minlength=len(ugv))
    cols = world.state_of_voxel[world.flat(voxels)]
    blocked = np.bincount(ray[cols < 0], minlength=len(ugv)) > 0
    valid = ~blocked & (length <= max_range_m) & (length > 0)
    keep = valid[ray]
    indptr = np.concatenate([[0], np.cumsum(np.bincount(ray[keep], minlength=len(ugv)))])
    return weight[keep], cols[keep], indptr, valid, n_vox, length
