"""The information planner: beams that most reduce the expected error per second.

Greedy sequential design under the posterior of the reconstruction's own linear-Gaussian
model. The expected reduction of the squared error from a beam with row ``a`` is the
A-optimal gain

    gain(a) = ||Sigma a||^2 / (a^T Sigma a + sigma^2),

and the planner picks, one beam after another, the rover cell and drone voxel with the
largest ``gain / seconds``, where the seconds are the rover's and the drone's travel from
where the previous pick left them (acceleration, turn and yaw included) plus the dwell.
After each pick ``Sigma`` is conditioned on it (Sherman-Morrison), so one batch, and the
batches of the other pairs planned with the same planner, never buy the same
information twice.

A fixed Gaussian prior would make this plan open-loop: ``Sigma`` would not depend on the
readings (Atanasov et al., ICRA 2014) and greedy A-optimal beams do no better than random
ones. The prior here is the reconstruction's amplitude-weighted one, ``D A^-1 D / lambda``
with ``D`` from the current estimate (:class:`swarm.estimate.SmoothReconstruction`), so
the posterior and the plan follow the gas as it is found (sequentially optimised
projections: Burger, Hauptmann, Helin, Hyvonen & Puska, Inverse Problems 37, 2021).

``Sigma`` is kept dense (n_state^2 floats: 128 MB at 4000 voxels). It is rebuilt from all
measured and pending beams in beam space (Woodbury) whenever the beams have grown by half
since the last rebuild; in between, it is only conditioned on each planned beam.
Above ``swarm.estimate.DENSE_MAX_STATE`` voxels (a 0.5 m world) ``Sigma`` is
``B S B^T``, with ``B = D P`` the weights times the prior's aggregation basis and ``S`` the
aggregates' dense posterior covariance (swarm.estimate.aggregation_basis).
Candidates are scored in two stages: an estimate of ``||Sigma a||^2`` from random probes
(``E ||Z^T Sigma a||^2 / k``, Hutchinson 1989) with the exact ``a^T Sigma a`` screens every
candidate, and the best ``shortlist`` are scored exactly.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from swarm.beams import beam_rows
from swarm.estimate import posterior_covariance
from swarm.plan.strategies import PlannedBeam, PlanState, Travel
from swarm.world import World


_FOLD = 64
"""Planned beams kept as a low-rank correction before they are folded into Sigma: a rank-64
update costs half as much per beam as a rank-16 one (0.53 against 0.97 ms at n = 3924)."""
_CACHE_NNZ = 30_000_000
"""Candidate rows kept per rover cell, in stored entries (~360 MB): all cells of the
thesis area at 1 m."""
_REBUILD_GROWTH = 1.5
"""Sigma is rebuilt under the current estimate's prior when the beams have grown by this."""


def _gather_rows(indptr, cols, vals, take):
    """Rows ``take`` of a CSR matrix given by its arrays: (row lengths, columns, values)."""
    starts = indptr[take]
    lens = indptr[take + 1] - starts
    ends = np.cumsum(lens)
    at = np.repeat(starts - (ends - lens), lens) + np.arange(int(ends[-1]) if len(ends) else 0)
    return lens, cols[at], vals[at]


def move_s(distance_m: np.ndarray, speed_mps: float, accel_mps2: float) -> np.ndarray:
    """Rest-to-rest travel time over ``distance_m`` with a trapezoidal speed profile, s."""
    d = np.asarray(distance_m, float)
    ramp = speed_mps ** 2 / accel_mps2
    return np.where(d >= ramp, d / speed_mps + speed_mps / accel_mps2, 2.0 * np.sqrt(d / accel_mps2))


def unseen_scaled(world, d: np.ndarray, rows: sp.csr_matrix) -> np.ndarray:
    """The planner's prior scales: ``d`` (n_state,), with each voxel that no beam of
    ``rows`` (measured and pending) has crossed raised to the largest scale in its 3 x 3 x 3
    neighbourhood, and at least to the crossed voxels' root-mean-square scale, each
    crossed voxel weighted by 1 / its number of crossing beams.

    The amplitude-weighted prior takes a voxel's scale from the estimate, which in a voxel
    no beam has crossed is only the smoothing's extrapolation, often 0. Two things follow:

    - a ground voxel beside a leak source is crossed only from a rover in its cell or by
      beams to a low drone, and at the 5 % floor the posterior called it known, so the
      planner never bought it (held-out H10: 0.162 after an hour, 99 % of the error in two
      such voxels; docs/results.md). An unobserved voxel may hold as much gas as its
      neighbours.
    - a second source far from the first is never looked for: the thesis' doubles waited
      10-13 minutes for the first beam through their second sphere (bench/sources.py). Before
      a beam crosses it, a voxel is taken to be like the voxels beams have crossed: its
      expected squared scale is their mean square (an empirical-Bayes moment estimate,
      Robbins 1956; Efron & Morris, JASA 70, 1975). It rises as gas is found and falls as
      crossed regions come up empty, so the search for more sources fades by itself once
      the area has been crossed.

    The crossed voxels are not a random sample of the area: the planner crosses the gas
    again and again, so their plain mean square overstates what the uncrossed rest holds
    and the plume's detail waits. Each crossed voxel is therefore weighted by the inverse
    of its inclusion propensity, taken as its number of crossings (Horvitz & Thompson,
    JASA 47, 1952): the much-crossed plume counts for as much as air crossed once.

    The estimate keeps its own scales.
    """
    counts = np.bincount(rows.indices, minlength=rows.shape[1])
    crossed = counts > 0
    if crossed.all():
        return d
    out = d.copy()
    unseen = ~crossed
    seen_rms = 0.0
    if crossed.any():
        w = 1.0 / counts[crossed]
        seen_rms = float(np.sqrt(np.sum(w * d[crossed] ** 2) / np.sum(w)))
    out[unseen] = np.maximum(np.maximum(d[unseen], world.neighbourhood_max(d)[unseen]), seen_rms)
    return out


class InfoPlanner:
    """Greedy information-per-second beams for one rover-drone combination at a time.

    One instance serves every pair (all but ``sections`` mode), so each pair's plan is
    conditioned on the beams already planned for the others.

    Parameters
    ----------
    world : World
        The state space; the rover and drone free spaces limit the candidates.
    travel : Travel
        Geodesic distances on the vehicles' grids.
    traversal : str
        Beam model of the reconstruction.
    max_range_m : float
    speeds : dict
        ``ugv_speed_mps``, ``ugv_accel_mps2``, ``ugv_turn_dps``, ``uav_speed_mps``,
        ``uav_accel_mps2``, ``uav_yaw_dps``, ``dwell_s``.
    length_m : float
        The reconstruction prior's correlation length, metres.
    batch : int
        Beams per decision.
    rover_radius_m : float
        Rover cells considered around the rover's position; ``rover_far`` more are drawn
        from a 4 m lattice over the whole area (:attr:`FAR_LATTICE_M`), so that far
        placements with new angles stay in reach.
    probes, shortlist : int
    sweep_window_s : float or None
        With sweeps (``strategy.sweep``): one reading per this many seconds of the drone's
        flight while its rover stands (swarm.sensors.sweep_window_s); None: no sweeps.
    track_rate_dps : float
        The pan-tilt unit's slew limit, deg/s: fan readings beyond it are not counted.
    coarse_start : bool
        Plan in aggregates twice the covariances' own cube (2 m cubes at 1 m voxels) until
        the readings number those aggregates, then in the reconstruction's own prior
        (:meth:`plan`).
    """

    FAR_LATTICE_M = 4.0
    """Spacing of the ground cells far rover placements are drawn from, m."""
    CANDIDATE_M = 1.0
    """Spacing of the candidate drone voxels, m: with voxels smaller than this they lie on a
    lattice of this spacing, so that a rover cell's candidate rows stay as many as at 1 m."""
    @property
    def lookahead(self) -> int:
        """The mission core plans a rover's next batch when one task is left, so that in the
        runtime the vehicles work while the planner computes; while the planner searches,
        only once the rover is done: a search leg planned ahead would still be flown after
        the reading before it had found the gas."""
        return 0 if self._searching else 1
    plans_paths = True
    """A batch is one path of the rover and the drone it was planned for: the mission core
    keeps it with them (swarm.mission.allocation)."""
    reads_estimate = False
    """The estimate enters only when Sigma is rebuilt (:meth:`_rebuild` solves it then), so
    the mission core need not solve it before every decision."""

    def __init__(self, world: World, travel: Travel, traversal: str, max_range_m: float,
                 speeds: dict, length_m: float, batch: int = 4, rover_radius_m: float = 3.0,
                 rover_far: int = 4, drone_radius_m: float = 4.0, drone_sample: int = 300,
                 probes: int = 32, screen: int = 1024, shortlist: int = 32, seed: int = 0,
                 sweep_window_s: float | None = None, track_rate_dps: float = 60.0,
                 coarse_start: bool = False, search: bool = False):
        self.world, self.travel = world, travel
        self.traversal, self.max_range_m = traversal, max_range_m
        self.sp = speeds
        self.batch, self.rover_radius_m, self.rover_far = batch, rover_radius_m, rover_far
        self.shortlist, self.screen = shortlist, screen
        self.drone_radius_m, self.drone_sample = drone_radius_m, drone_sample
        gy, gx = np.nonzero(world.ugv_free)
        self.ground = world.centre_m(np.stack([gx, gy, np.zeros_like(gx)], axis=1))
        step = max(1, int(round(self.FAR_LATTICE_M / world.voxel_m)))
        self._lattice = np.flatnonzero((gx % step == step // 2) & (gy % step == step // 2))
        """Ground cells far placements are drawn from: few enough that their candidate
        rows stay cached (a draw among all cells computed ~3900 new rows 4 times a pick,
        a fifth of a mission's CPU time)."""
        c = self._step = max(1, int(round(self.CANDIDATE_M / world.voxel_m)))
        az, ay, ax = np.nonzero(world.uav_free)
        on = (ax % c == c // 2) & (ay % c == c // 2) & (az % c == c // 2)
        az, ay, ax = az[on], ay[on], ax[on]
        self.air = world.centre_m(np.stack([ax, ay, az], axis=1))
        self.air_ijk = np.stack([ax, ay, az], axis=1)
        self._ground_nodes, self._air_nodes = travel.nodes(True, self.ground), travel.nodes(False, self.air)
        self._air_at = np.full(world.shape, -1, np.int64)
        self._air_at[az, ay, ax] = np.arange(len(ax))
        self.sweep_window_s, self.track_rate_dps = sweep_window_s, track_rate_dps
        if not len(self.ground) or not len(self.air):
            raise ValueError("no free ground cell or no free drone voxel")
        n = world.n_state
        from swarm.estimate import smooth_prior

        self._own_prior = smooth_prior(world, length_m)
        self.prior = self._own_prior
        """The prior Sigma is built from: the reconstruction's own (the same object:
        swarm.estimate.smooth_prior), or during a coarse start a coarser one."""
        if coarse_start:
            self.prior = smooth_prior(world, length_m, cube=2 * self._own_prior.cube)
        self.prior.a_inv, self._own_prior.a_inv  # computed now, before any mission clock runs
        self._rng = np.random.default_rng(seed)
        self._z = self._rng.standard_normal((probes, n))
        self.sigma_cov: np.ndarray | None = None
        self._sz: np.ndarray | None = None
        """``Sigma Z^T`` (n, probes), the probes' products, kept in the order the screen's
        sparse products read (a transposed view would be copied by each of them)."""
        self._noise_var = 1.0
        self._built_beams = -1
        self._rows_cache: dict[int, tuple] = {}
        self._rows_nnz = 0
        self.rebuilds = 0
        self._low = np.empty((0, self.prior.a_inv.shape[0]))
        self._basis: sp.csr_matrix | None = None
        """With an aggregation basis (swarm.estimate.SmoothPrior): ``B = D P`` (n, r).
        Sigma is then ``B S B^T``, and :attr:`sigma_cov` holds ``S``, the aggregates'
        posterior covariance."""
        self._zb = self._z
        """The probes in :attr:`sigma_cov`'s unknowns: ``Z B`` with a basis, else ``Z``."""
        self._searching = bool(search)
        """Whether the planner still searches (:meth:`_search_pick`): until a reading shows
        gas, or no candidate crosses a cell no beam has crossed."""
        if search:
            from swarm.estimate import aggregation_basis

            cells, _ = aggregation_basis(world, cube=max(1, int(round(0.5 * length_m / world.voxel_m))))
            self._cell = cells.tocsr().indices
            """The search cell of each state voxel: half the prior's correlation length
            across, the smallest blob the prior expects."""
            z_m = (world.voxel_of_state // (world.shape[1] * world.shape[2]) + 0.5) * world.voxel_m
            self._cell_size = np.bincount(self._cell, np.exp(-z_m / length_m))
            """What crossing each cell is worth: its free voxels, each weighted by
            ``exp(-height / length_m)``. Gas is released at or near the ground (a leak, a
            landfill's surface), where its plume is narrowest and most easily missed; aloft
            it has spread, and any beam crosses it (the Gaussian plume's spread grows with
            the distance from its source: Pasquill 1961). Counted evenly, a 5-voxel leak at
            a wall's foot was found after 396 s against 85 s (held-out H13, docs/results.md)."""
            self._closed = np.zeros(len(self._cell_size), bool)
        self._quad_cache = np.full((len(self.ground), len(self.air)), np.nan)
        """``a^T Sigma a`` of the beam from each rover cell to each candidate drone voxel
        under the dense :attr:`sigma_cov` without the low-rank correction (NaN: not yet
        computed). Sigma's dense part changes only at a fold or a rebuild, so a pick reuses
        what earlier picks computed for the same beams (:meth:`_quadratic`)."""

    # -- the posterior ----------------------------------------------------------------
    def _rebuild(self, state: PlanState) -> None:
        """Sigma from every measured and pending beam under the current weighted prior
        (:func:`swarm.estimate.posterior_covariance`)."""
        recon = state.recon
        recon.solve()
        d = np.asarray(recon.weights, float)
        lam, sigma = recon.lam, recon.sigma
        if not recon.detected:
            # no gas seen yet (none, or readings within the noise): plan to explore, under a
            # unit prior and a noise of a tenth of one voxel's prior std. Under the prior the
            # noise-only data fit, every beam would buy almost nothing and the cheapest one,
            # a repeat, would win again and again
            lam, sigma = 1.0, 0.1 * float(np.sqrt(np.median(np.diag(self.prior.a_inv))))
        rows = [recon.matrix()] if recon.n_beams else []
        rows += [b.row for b in state.pending if b.row is not None]
        md = sp.vstack(rows, format="csr") if rows else sp.csr_matrix((0, self.world.n_state))
        if recon.detected:
            d = unseen_scaled(self.world, d, md)
        if self.prior.basis is None:
            self._basis, self._zb = None, self._z
            cov = posterior_covariance(self.prior, (md @ sp.diags(d)).tocsr(), d, lam, sigma, out=self.sigma_cov)
        else:
            # S of the weighted prior restricted to the basis (u = P v, so x = D P v). The
            # prior's variance within the aggregates is left out: counted as independent
            # per-voxel detail (diagonal, reduced by each voxel's own readings) it made the
            # 0.5 m missions worse, error 0.36-0.39 against 0.24-0.26 after 10 minutes on
            # M0-0 / centred, seeds 1-3 (docs/benchmarks.md)
            self._basis = (sp.diags(d) @ self.prior.basis).tocsr()
            self._zb = np.asarray(self._basis.T @ self._z.T).T
            cov = posterior_covariance(self.prior, self._in_aggregates(md), np.ones(self._basis.shape[1]),
                                       lam, sigma, out=self.sigma_cov)
        self.sigma_cov = cov
        self._low = np.empty((0, cov.shape[0]))
        zs = self._zb @ cov
        self._sz = np.ascontiguousarray(zs.T) if self._basis is None else np.asarray(self._basis @ zs.T)
        self._noise_var = sigma ** 2
        self._built_beams = recon.n_beams + len(state.pending)
        self.rebuilds += 1
        self._quad_cache.fill(np.nan)

    def condition(self, row: sp.csr_matrix, noise_var: float | None = None) -> None:
        """Condition Sigma on one more (planned) beam (Sherman-Morrison).

        The updates are kept as rows ``V`` of a low-rank correction, ``Sigma - V^T V``,
        and folded into the dense matrix every ``_FOLD`` beams (one BLAS-3 pass over
        Sigma instead of one per beam). With an aggregation basis, on ``S`` with the
        aggregates' row ``a B``."""
        b = self._in_aggregates(row)
        u = self._aggregate_rows(b)[:, 0]
        delta = float(b.data @ u[b.indices]) + (self._noise_var if noise_var is None else noise_var)
        v = u / np.sqrt(delta)
        self._low = np.vstack([self._low, v[None]])
        self._sz -= np.outer(v if self._basis is None else np.asarray(self._basis @ v), self._zb @ v)
        if len(self._low) >= _FOLD:
            self._fold()

    def _fold(self) -> None:
        if len(self._low):
            from scipy.linalg.blas import dgemm

            # Sigma is symmetric: its C-order buffer is also the Fortran-order Sigma
            dgemm(-1.0, self._low, self._low, beta=1.0, c=self.sigma_cov.T, trans_a=1,
                  overwrite_c=True)
            self._low = np.empty((0, self.sigma_cov.shape[0]))
            self._quad_cache.fill(np.nan)

    def _sigma_rows(self, rows: sp.csr_matrix) -> np.ndarray:
        """``Sigma a`` of every row ``a`` of ``rows`` (n, K), low-rank correction included.

        One sparse-dense product: for each stored entry it adds a (contiguous) row of
        Sigma, without first copying the rows it needs (2.3 times faster than a product
        per row of gathered rows, 128 beams at n = 3924). With an aggregation basis,
        ``B S B^T a``."""
        u = self._aggregate_rows(self._in_aggregates(rows))
        return u if self._basis is None else np.asarray(self._basis @ u)

    def _in_aggregates(self, rows: sp.csr_matrix) -> sp.csr_matrix:
        """Beam rows in :attr:`sigma_cov`'s unknowns: ``rows B`` with a basis, else ``rows``."""
        return rows if self._basis is None else (rows @ self._basis).tocsr()

    def _aggregate_rows(self, rows: sp.csr_matrix) -> np.ndarray:
        """``S a`` of every row ``a`` of ``rows`` in :attr:`sigma_cov`'s unknowns (r, K),
        low-rank correction included."""
        u = np.asarray(rows @ self.sigma_cov).T          # Sigma symmetric: (R Sigma)^T = Sigma R^T
        if len(self._low):
            u -= self._low.T @ np.asarray(rows @ self._low.T).T
        return u

    # -- candidates -------------------------------------------------------------------
    def _rover_options(self, ugv_m: np.ndarray) -> np.ndarray:
        dist = self.travel.distance_to_nodes_m(True, ugv_m, self._ground_nodes)
        near = np.flatnonzero(dist <= self.rover_radius_m + 1e-9)
        reach = np.flatnonzero(np.isfinite(dist[self._lattice]))
        reach = self._lattice[reach] if len(reach) else np.flatnonzero(np.isfinite(dist))
        far = self._rng.choice(reach, size=min(self.rover_far, len(reach)), replace=False)
        return np.unique(np.r_[near, far])

    def _rows_from(self, gi: int):
        """Beams from ground cell ``gi`` to every drone voxel with line of sight (cached):
        the drone voxels' indices, the rows as CSR arrays (indptr, indices, data), and each
        drone voxel's row (-1: no line of sight)."""
        hit = self._rows_cache.get(gi)
        if hit is None:
            g = np.repeat(self.ground[gi][None], len(self.air), axis=0)
            rows = beam_rows(self.world, g, self.air, self.traversal, self.max_range_m)
            keep = np.flatnonzero(rows.valid)
            r = rows.rows[keep].tocsr()
            at = np.full(len(self.air), -1, np.int64)
            at[keep] = np.arange(len(keep))
            hit = (keep, r.indptr.astype(np.int64), r.indices, r.data, at)
            self._rows_nnz += r.nnz
            while self._rows_nnz > _CACHE_NNZ and self._rows_cache:
                self._rows_nnz -= len(self._rows_cache.pop(next(iter(self._rows_cache)))[2])
            self._rows_cache[gi] = hit
        return hit

    def _seconds(self, ugv_m, uav_m, g_idx, a_idx) -> np.ndarray:
        """Estimated time to measure, from the rover at ``ugv_m`` and the drone at
        ``uav_m``, the beams from rover cells ``ground[g_idx]`` to drone voxels
        ``air[a_idx]`` (K,), s."""
        s = self.sp
        cells, at = np.unique(g_idx, return_inverse=True)
        dg = self.travel.distance_to_nodes_m(True, ugv_m, self._ground_nodes[cells])
        t_g = move_s(dg, s["ugv_speed_mps"], s["ugv_accel_mps2"])
        t_g = (t_g + np.where(dg > 0, 90.0 / s["ugv_turn_dps"], 0.0))[at]  # turn there, roughly
        da = self.travel.distance_to_nodes_m(False, uav_m, self._air_nodes[a_idx])
        t_a = move_s(da, s["uav_speed_mps"], s["uav_accel_mps2"])
        # yaw to face the rover: bearing change from the old to the new line of sight
        g_pos, a_pos = self.ground[g_idx], self.air[a_idx]
        b0 = np.arctan2(ugv_m[1] - uav_m[1], ugv_m[0] - uav_m[0])
        b1 = np.arctan2(g_pos[:, 1] - a_pos[:, 1], g_pos[:, 0] - a_pos[:, 0])
        dyaw = np.degrees(np.abs(np.angle(np.exp(1j * (b1 - b0)))))
        t_a = t_a + dyaw / s["uav_yaw_dps"]
        return np.maximum(t_g, t_a) + s["dwell_s"]

    def _candidates(self, ugv_m: np.ndarray, uav_m: np.ndarray):
        """Candidate beams (rover cell, drone voxel, row): the rover cells of
        :meth:`_rover_options`, each with the drone voxels near the drone and a random
        sample of the others."""
        near = np.linalg.norm(self.air - uav_m[None], axis=1) <= self.drone_radius_m
        g_idx, a_idx, parts = [], [], []
        for gi in self._rover_options(ugv_m):
            keep, indptr, cols, vals, _ = self._rows_from(int(gi))
            if not len(keep):
                continue
            if len(keep) > self.drone_sample:
                mask = near[keep]
                mask[self._rng.integers(0, len(keep), self.drone_sample)] = True
                take = np.flatnonzero(mask)
            else:
                take = np.arange(len(keep))
            g_idx.append(np.full(len(take), gi))
            a_idx.append(keep[take])
            parts.append(_gather_rows(indptr, cols, vals, take))
        if not parts:
            return None
        rows = self._csr(np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
                         np.concatenate([p[2] for p in parts]))
        return np.concatenate(g_idx), np.concatenate(a_idx), rows

    def _csr(self, lens: np.ndarray, cols: np.ndarray, vals: np.ndarray) -> sp.csr_matrix:
        """Rows (len(lens), n_state) from their lengths, columns and values in row order."""
        indptr = np.zeros(len(lens) + 1, np.int64)
        np.cumsum(lens, out=indptr[1:])
        return sp.csr_matrix((vals, cols, indptr), shape=(len(lens), self.world.n_state))

    def _quadratic(self, rows: sp.csr_matrix, g_idx: np.ndarray, a_idx: np.ndarray) -> np.ndarray:
        """Exact ``a^T Sigma a`` of every row (K,): the beams from rover cells
        ``ground[g_idx]`` to drone voxels ``air[a_idx]``. The dense part comes from
        :attr:`_quad_cache` where an earlier pick computed it, else from Sigma's entries among
        the row's voxels (:meth:`_dense_quadratic`); the low-rank correction is subtracted
        here. With an aggregation basis, ``b^T S b`` of the aggregates' rows ``b = a B``."""
        quad = self._quad_cache[g_idx, a_idx]
        todo = np.flatnonzero(np.isnan(quad))
        if len(todo):
            key, first, back = np.unique(self._beam_key(g_idx[todo], a_idx[todo]), return_index=True,
                                         return_inverse=True)
            fresh = self._dense_quadratic(self._in_aggregates(rows[todo[first]]))
            self._quad_cache.flat[key] = fresh
            quad[todo] = fresh[back.ravel()]
        if len(self._low):
            quad -= np.sum(np.asarray(self._in_aggregates(rows) @ self._low.T) ** 2, axis=1)
        return quad

    def _beam_key(self, g_idx, a_idx) -> np.ndarray:
        """One integer per beam from rover cells ``ground[g_idx]`` to drone voxels
        ``air[a_idx]``: its flat index in :attr:`_quad_cache`."""
        return np.asarray(g_idx) * len(self.air) + np.asarray(a_idx)

    def _dense_quadratic(self, rows: sp.csr_matrix) -> np.ndarray:
        """``a^T Sigma a`` of every row (K,) under the dense :attr:`sigma_cov` alone, from its
        entries among the row's voxels: the diagonal once and each pair below it twice
        (Sigma is symmetric), which halves the scattered reads of Sigma (5 times faster than
        every ordered pair, 1024 rows)."""
        indptr, cols, vals = rows.indptr, rows.indices, rows.data
        counts = np.diff(indptr)
        owner = np.repeat(np.arange(len(counts)), counts)
        quad = np.bincount(owner, vals * vals * self.sigma_cov[cols, cols],
                           minlength=len(counts)).astype(float, copy=False)   # empty: int
        later = np.repeat(counts, counts) - 1 - (np.arange(len(cols)) - np.repeat(indptr[:-1], counts))
        first = np.repeat(np.arange(len(cols)), later)     # each entry with each later one
        second = first + 1 + np.arange(len(first)) - np.repeat(np.cumsum(later) - later, later)
        w = vals[first] * vals[second] * self.sigma_cov[cols[first], cols[second]]
        quad += 2.0 * np.bincount(owner[first], w, minlength=len(counts))
        return quad

    FAN_BEAMS = 3
    """Beams that stand for a sweep's fan in the planner's score, each for an equal share of
    its readings (their noise variance divided by that share)."""

    def _fans(self, gi: int, uav_m: np.ndarray, a_idx: np.ndarray, most: int = FAN_BEAMS):
        """The fans of sweeps from rover cell ``gi`` while the drone flies from ``uav_m``
        straight to each voxel ``air[a_idx]`` (K,): for each of up to ``most`` points
        evenly along the way (snapped to drone voxels, with line of sight, within
        the tracking limit), the candidate it belongs to, its row's CSR parts, its noise
        variance as a multiple of one reading's and its drone voxel (an index of ``air``).

        The sweep gives one reading per window of the flight (the time at cruise speed,
        acceleration included); its fan's beams are nearly parallel, so a few stand for
        all of them."""
        keep, indptr, cols, vals, at = self._rows_from(gi)
        s = self.sp
        p, q = uav_m[None], self.air[a_idx]
        legs = np.linalg.norm(q - p, axis=1)
        readings = np.floor(move_s(legs, s["uav_speed_mps"], s["uav_accel_mps2"]) / self.sweep_window_s)
        share = np.minimum(readings, most)
        owner, frac = [], []
        for j in range(int(share.max()) if len(share) else 0):
            has = np.flatnonzero(share > j)
            owner.append(has)
            frac.append((j + 0.5) / share[has])
        owner, frac = np.concatenate(owner), np.concatenate(frac)
        pts = p + frac[:, None] * (q[owner] - p)
        ijk = self.world.voxel_of(pts)
        if self._step > 1:   # the nearest candidate voxel (CANDIDATE_M)
            ijk = np.minimum((ijk // self._step) * self._step + self._step // 2,
                             np.array(self.world.shape[::-1]) - 1)
        air = self._air_at[ijk[:, 2], ijk[:, 1], ijk[:, 0]]
        row = np.where(air >= 0, at[np.maximum(air, 0)], -1)
        # the line of sight turns at speed * sin(angle to it) / range
        los = pts - self.ground[gi][None]
        heading = (q[owner] - p) / np.maximum(legs[owner], 1e-9)[:, None]
        rng = np.maximum(np.linalg.norm(los, axis=1), 1e-9)
        sin = np.linalg.norm(np.cross(heading, los / rng[:, None]), axis=1)
        rate = np.degrees(s["uav_speed_mps"] * sin / rng)
        ok = (row >= 0) & (rate <= self.track_rate_dps)
        owner, row = owner[ok], row[ok]
        noise = share[owner] / readings[owner]
        return owner, _gather_rows(indptr, cols, vals, row), noise, air[ok]

    def _candidate_set(self, ugv_m: np.ndarray, uav_m: np.ndarray):
        """What both picks score: the candidates (:meth:`_candidates`: rover cells, drone
        voxels, rows), their seconds (:meth:`_seconds`) and the fans of those whose rover
        stays (:meth:`_fan_rows`), or None without a candidate."""
        cand = self._candidates(ugv_m, uav_m)
        if cand is None:
            return None
        g_idx, a_idx, rows = cand
        return (g_idx, a_idx, rows, self._seconds(ugv_m, uav_m, g_idx, a_idx),
                self._fan_rows(ugv_m, uav_m, g_idx, a_idx))

    def _pick(self, ugv_m: np.ndarray, uav_m: np.ndarray):
        """The best candidate by gain per second: probes screen every candidate, the exact
        ``a^T Sigma a`` scores the best ``screen``, the exact gain the best ``shortlist``.
        With sweeps, a candidate whose rover stays where it is also buys its fan
        (:meth:`_fans`), and its gain is the joint gain of its beam and its fan's."""
        cand = self._candidate_set(ugv_m, uav_m)
        if cand is None:
            return None
        g_idx, a_idx, rows, secs, fan = cand
        k = len(g_idx)
        numer = np.mean((rows @ self._sz) ** 2, axis=1)          # ~ ||Sigma a||^2
        if fan is None:
            screen = np.argsort(numer / secs)[-self.screen:]
            delta = self._quadratic(rows[screen], g_idx[screen], a_idx[screen]) + self._noise_var
            top = screen[np.argsort(numer[screen] / delta / secs[screen])[-self.shortlist:]]
        else:
            owner, fan_rows, fan_noise, here, fan_air = fan
            fan_numer = np.mean((fan_rows @ self._sz) ** 2, axis=1)
            screen = np.argsort((numer + np.bincount(owner, fan_numer, k)) / secs)[-self.screen:]
            delta = self._quadratic(rows[screen], g_idx[screen], a_idx[screen]) + self._noise_var
            inside = np.flatnonzero(np.isin(owner, screen))
            fan_delta = self._quadratic(fan_rows[inside], np.full(len(inside), here), fan_air[inside]) + \
                self._noise_var * fan_noise[inside]
            fan_gain = np.bincount(owner[inside], fan_numer[inside] / fan_delta, k)
            score = (numer[screen] / delta + fan_gain[screen]) / secs[screen]
            top = screen[np.argsort(score)[-self.shortlist:]]
        exact = self._exact_scores(rows, g_idx, a_idx, top, secs, fan)
        t = top[int(np.argmax(exact))]
        picked = [(rows[t], self._noise_var)]
        if fan is not None:
            picked += [(fan_rows[j], self._noise_var * fan_noise[j]) for j in np.flatnonzero(owner == t)]
        return float(exact.max()), int(g_idx[t]), int(a_idx[t]), picked

    SEARCH_SHORTLIST = 64
    """Search candidates whose whole fan is traversed (:meth:`_search_pick`)."""

    def _crossed_cells(self, rows: sp.csr_matrix) -> tuple[np.ndarray, np.ndarray]:
        """Each state voxel a row crosses by over a quarter of a voxel's edge, as (row,
        search cell) pairs: two (m,) int arrays."""
        hit = rows.data > 0.25 * self.world.voxel_m
        row_of = np.repeat(np.arange(rows.shape[0]), np.diff(rows.indptr))[hit]
        return row_of, self._cell[rows.indices[hit]]

    def _open_crossed(self, rows: sp.csr_matrix) -> np.ndarray:
        """Per row (K,): the state voxels it crosses whose search cell no beam has crossed."""
        row_of, cell = self._crossed_cells(rows)
        return np.bincount(row_of, ~self._closed[cell], rows.shape[0])

    def _close(self, rows: sp.csr_matrix) -> None:
        """Mark the search cells ``rows`` cross as crossed."""
        self._closed[self._crossed_cells(rows)[1]] = True

    def _search_pick(self, ugv_m: np.ndarray, uav_m: np.ndarray):
        """The candidate that crosses the most volume no beam has crossed, per second.

        Before any reading shows gas, the A-optimal gain under the Gaussian prior prefers
        cheap local variance: a 1-m beam straight up from the rover buys 2.26 per second
        against 0.64 for a flight across the area (docs/results.md). But the gas is
        non-negative, so an empty reading says that every voxel it crosses is empty, not
        only their sum. The search therefore buys coverage: the free voxels of the search
        cells (:attr:`_cell`, weighted towards the ground: :attr:`_cell_size`) that the
        beam, and with a sweep every reading of its fan, crosses for the first time, per
        second (the detection-search view of Koopman, Oper.
        Res. 4, 1956: effort where the target may still be). Probes of 3 fan beams, each
        counted for its share of the readings, screen the candidates; the best
        :attr:`SEARCH_SHORTLIST` are scored with every reading of their fans.

        Returns
        -------
        (score, rover cell, drone voxel, rows to close) or None
        """
        cand = self._candidate_set(ugv_m, uav_m)
        if cand is None:
            return None
        g_idx, a_idx, rows, secs, fan = cand
        k = len(g_idx)
        rough = self._open_crossed(rows)
        if fan is not None:
            owner, fan_rows, fan_noise, here, _ = fan
            rough = rough + np.bincount(owner, self._open_crossed(fan_rows) / fan_noise, k)
        top = np.argsort(rough / secs)[-self.SEARCH_SHORTLIST:]
        parts = [rows[top]]
        owners = [np.arange(len(top))]
        if fan is not None:
            stay = np.flatnonzero(g_idx[top] == here)
            if len(stay):
                f_owner, (lens, cols, vals), _, _ = self._fans(here, uav_m, a_idx[top[stay]], most=1 << 20)
                parts.append(self._csr(lens, cols, vals))
                owners.append(stay[f_owner])
        every = sp.vstack(parts, format="csr")
        owner = np.concatenate(owners)
        row_of, cell = self._crossed_cells(every)
        n_cells = len(self._cell_size)
        key = np.unique(owner[row_of] * n_cells + cell)
        c_owner, c_cell = np.divmod(key, n_cells)
        cover = np.bincount(c_owner, self._cell_size[c_cell] * ~self._closed[c_cell], len(top))
        best = int(np.argmax(cover / secs[top]))
        t = top[best]
        return float(cover[best] / secs[t]), int(g_idx[t]), int(a_idx[t]), every[owner == best]

    def _exact_scores(self, rows: sp.csr_matrix, g_idx: np.ndarray, a_idx: np.ndarray, top: np.ndarray,
                      secs: np.ndarray, fan) -> np.ndarray:
        """Exact gain per second of candidates ``top`` (len(top),): ``||Sigma a||^2 /
        (a^T Sigma a + sigma^2) / seconds``, and for a candidate with a fan the joint gain of
        its beam and its fan's (:meth:`_joint_gain`). ``rows``, ``g_idx``, ``a_idx`` as from
        :meth:`_candidates`, ``fan`` as from :meth:`_fan_rows`."""
        sub = rows[top]
        delta = self._quadratic(sub, g_idx[top], a_idx[top]) + self._noise_var
        if fan is None:
            u = self._sigma_rows(sub)
            return np.sum(u * u, axis=0) / delta / secs[top]
        owner, fan_rows, fan_noise, here, fan_air = fan
        mine = [np.flatnonzero(owner == c) for c in top]
        fans = np.concatenate(mine)
        # the shortlist's fans cross each other's drone voxels (in a 20-minute mission 39 %
        # of these rows were distinct): Sigma a once per beam
        beam = np.r_[self._beam_key(g_idx[top], a_idx[top]), self._beam_key(here, fan_air[fans])]
        _, first, at_beam = np.unique(beam, return_index=True, return_inverse=True)
        at_beam = at_beam.ravel()
        distinct = sp.vstack([sub, fan_rows[fans]], format="csr")[first]
        u = self._sigma_rows(distinct)                            # Sigma a, exact
        exact = np.sum(u[:, at_beam[:len(top)]] ** 2, axis=0) / delta / secs[top]
        gram = np.asarray(distinct @ u)                           # A Sigma A^T, every pair
        at = len(top)
        for i, c in enumerate(top):
            if len(mine[i]):
                cols = at_beam[np.r_[i, at:at + len(mine[i])]]
                noise = self._noise_var * np.r_[1.0, fan_noise[mine[i]]]
                exact[i] = self._joint_gain(gram[np.ix_(cols, cols)], u[:, cols], noise) / secs[c]
                at += len(mine[i])
        return exact

    def _fan_rows(self, ugv_m, uav_m, g_idx, a_idx):
        """The fan beams of the candidates whose rover stays (:meth:`_fans`), as (owner,
        rows, noise multiple, the rover's cell, drone voxels), or None (no sweeps, or the
        rover is off the ground grid)."""
        if self.sweep_window_s is None:
            return None
        here = np.flatnonzero(np.all(np.abs(self.ground - ugv_m[None]) < 1e-6, axis=1))
        if not len(here):
            return None
        stay = np.flatnonzero(g_idx == here[0])
        owner, (lens, cols, vals), noise, air = self._fans(int(here[0]), uav_m, a_idx[stay])
        return stay[owner], self._csr(lens, cols, vals), noise, int(here[0]), air

    @staticmethod
    def _joint_gain(gram: np.ndarray, us: np.ndarray, noise_var: np.ndarray) -> float:
        """A-optimal gain of beams measured together, ``tr(S^-1 U^T U)`` with
        ``U = Sigma A^T`` (``us``, (n, r)), ``gram = A Sigma A^T`` (r, r) and
        ``S = gram + diag(noise_var)``: a beam and its fan."""
        smat = 0.5 * (gram + gram.T) + np.diag(noise_var)
        return float(np.trace(np.linalg.solve(smat, us.T @ us)))

    def plan(self, state: PlanState, rng: np.random.Generator, limit: int) -> list[PlannedBeam]:
        recon = state.recon
        if self.prior is not self._own_prior and recon.n_beams >= self.prior.basis.shape[1]:
            # coarse-to-fine: as many readings as coarse unknowns determine the coarse field;
            # from here on the detail is what the next beams can buy
            self.prior, self.sigma_cov = self._own_prior, None   # rebuilt below
        if self._searching:
            recon.solve()
            self._searching = not recon.detected
            if self._searching:
                if recon.n_beams:
                    self._close(recon.matrix())
                for b in state.pending:
                    if b.row is not None:
                        self._close(b.row)
            else:
                self.sigma_cov = None    # gas: from here on the posterior under its prior
        beams = recon.n_beams + len(state.pending)
        if not self._searching and (self.sigma_cov is None or beams >= _REBUILD_GROWTH * max(self._built_beams, 16)
                                    or (self._built_beams == 0 and beams > 0)):
            self._rebuild(state)
        ugv_m, uav_m = np.asarray(state.ugv_m, float), np.asarray(state.uav_m, float)
        out = []
        # one search leg at a time: a batch of long search flights would still be flown
        # after the first of them finds the gas
        for _ in range(min(1 if self._searching else self.batch, limit)):
            if self._searching:
                best = self._search_pick(ugv_m, uav_m)
                if best is not None and best[0] > 0:
                    _, gi, ai, crossed = best
                    self._close(crossed)
                    ugv_m, uav_m = self.ground[gi], self.air[ai]
                    out.append(PlannedBeam(ugv_m.copy(), uav_m.copy(), "info", crossed[0].indices.copy(),
                                           crossed[0]))
                    continue
                # every cell in reach crossed and no gas: the A-optimal gain from here on
                self._searching = False
                self._rebuild(state)
            best = self._pick(ugv_m, uav_m)
            if best is None:
                break
            _, gi, ai, picked = best
            for r, noise_var in picked:
                self.condition(r, noise_var)
            row = picked[0][0]
            ugv_m, uav_m = self.ground[gi], self.air[ai]
            out.append(PlannedBeam(ugv_m.copy(), uav_m.copy(), "info", row.indices.copy(), row))
        if not out:
            raise RuntimeError("no beam with line of sight from any rover cell near the rover")
        return out
