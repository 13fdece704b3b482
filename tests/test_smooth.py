"""The smooth non-negative reconstruction: against a reference solver, its prior operator,
its hyper-parameters and its uncertainty."""

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import lsq_linear

from sim.scenarios import map_heights, plume
from swarm.beams import beam_rows
from swarm.estimate import SmoothReconstruction, gradient_operator, plume_error
from swarm.world import build_world


@pytest.fixture(scope="module")
def small_world():
    """8 m x 8 m x 4 m with a 2 m x 2 m tower standing in the middle (n_state = 240)."""
    h = np.zeros((80, 80))
    h[30:50, 30:50] = 4.0
    return build_world(h, (8.0, 8.0, 4.0), 1.0)


def _random_beams(world, rng, n):
    gy, gx = np.nonzero(world.ugv_free)
    az, ay, ax = np.nonzero(world.uav_free)
    i, j = rng.integers(len(gx), size=4 * n), rng.integers(len(ax), size=4 * n)
    ugv = world.centre_m(np.c_[gx[i], gy[i], np.zeros_like(i)])
    uav = world.centre_m(np.c_[ax[j], ay[j], az[j]])
    rows = beam_rows(world, ugv, uav, "exact")
    return rows.rows[np.flatnonzero(rows.valid)[:n]]


def _blob(world, centre, radius):
    nz, ny, nx = world.shape
    z, y, x = np.meshgrid(*[np.arange(k) + 0.5 for k in (nz, ny, nx)], indexing="ij")
    r = np.sqrt((x - centre[0]) ** 2 + (y - centre[1]) ** 2 + (z - centre[2]) ** 2)
    return world.truth_state(np.clip(1.0 - r / radius, 0.0, None))


def test_gradient_joins_exactly_the_face_neighbouring_free_voxels(small_world):
    g, a = gradient_operator(small_world, 4.0)
    coords = np.stack(np.unravel_index(small_world.voxel_of_state, small_world.shape), axis=1)
    ends = [np.sort(g.indices[g.indptr[k]:g.indptr[k + 1]]) for k in range(g.shape[0])]
    assert all(len(e) == 2 for e in ends)
    assert np.allclose(g @ np.ones(small_world.n_state), 0.0)   # a constant is not penalised
    edges = {tuple(e) for e in ends}
    # brute force: every pair of state voxels one index step apart, and no other
    index = {tuple(c): k for k, c in enumerate(coords)}
    expected = set()
    for c, k in index.items():
        for axis in range(3):
            n = list(c)
            n[axis] += 1
            if tuple(n) in index:
                expected.add(tuple(sorted((k, index[tuple(n)]))))
    assert edges == expected
    # the tower's voxels are not in the state, so nothing links its two sides
    assert small_world.occupied[:, 3:5, 3:5].all()


@pytest.mark.parametrize("weighted", [False, True])
def test_estimate_matches_a_reference_bounded_least_squares_solver(small_world, weighted):
    rng = np.random.default_rng(4)
    truth = _blob(small_world, (2.0, 2.0, 1.5), 3.0) + 0.5 * _blob(small_world, (6.5, 6.0, 2.5), 2.0)
    m = _random_beams(small_world, rng, 60)
    y = m @ truth + rng.normal(0.0, 0.02, m.shape[0])
    rec = SmoothReconstruction(small_world, noise_std=0.02, length_m=4.0, weighted=weighted)
    for k in range(m.shape[0]):
        rec.add(m[k], y[k])
    x = rec.solve()
    lam, sigma = rec.lam, rec.sigma
    d = rec.weights if weighted else np.ones(small_world.n_state)
    eps = (1.0 / 4.0) ** 2
    # the stated objective, stacked: ||M x - y||^2 / s^2 + lam (||G D^-1 x||^2 + eps ||D^-1 x||^2)
    dinv = sp.diags(1.0 / d)
    stacked = sp.vstack([m / sigma, np.sqrt(lam) * rec.prior.g @ dinv,
                         np.sqrt(lam * eps) * dinv]).toarray()
    rhs = np.r_[y / sigma, np.zeros(stacked.shape[0] - m.shape[0])]
    ref = lsq_linear(stacked, rhs, bounds=(0.0, np.inf), tol=1e-14, lsmr_tol="auto",
                     max_iter=10_000).x
    assert np.linalg.norm(x - ref) <= 1e-4 * np.linalg.norm(ref)
    assert x.min() >= 0.0
    assert np.isclose(x, 0.0).any()           # the bound is active somewhere: it matters


def test_estimate_is_non_negative_where_tikhonov_goes_negative(open_world):
    from swarm.estimate import Reconstruction

    rng = np.random.default_rng(7)
    truth = open_world.truth_state(plume("side"))
    m = _random_beams(open_world, rng, 150)
    y = m @ truth
    smooth, tik = SmoothReconstruction(open_world), Reconstruction(open_world.n_state, 1.0)
    for k in range(m.shape[0]):
        smooth.add(m[k], y[k])
        tik.add(m[k], y[k])
    assert tik.solve().min() < -0.01
    assert smooth.solve().min() >= 0.0
    assert plume_error(smooth.x, truth) < plume_error(tik.x, truth)


def test_lambda_follows_the_data_not_the_scale(open_world):
    """Marginal likelihood: readings scaled by k leave the estimate scaled by k."""
    rng = np.random.default_rng(2)
    truth = open_world.truth_state(plume("centred"))
    m = _random_beams(open_world, rng, 120)
    out = []
    for k in (1.0, 1000.0):
        rec = SmoothReconstruction(open_world, weighted=False)
        for i in range(m.shape[0]):
            rec.add(m[i], k * float((m[i] @ truth)[0]))
        out.append(rec.solve() / k)
    assert np.linalg.norm(out[0] - out[1]) <= 1e-3 * np.linalg.norm(out[0])


def test_sigma_rises_to_the_scatter_of_repeated_lines_and_not_below_the_sensors(open_world):
    """Lines read three times each whose readings scatter by far more than the sensor's
    stated noise (poses metres off, a plume that moved between readings of one line) get
    their scatter as sigma by marginal likelihood: no field explains two readings of one
    line that differ. Readings with the stated noise keep the stated sigma exactly."""
    rng = np.random.default_rng(5)
    truth = 1000.0 * open_world.truth_state(plume("centred"))
    lines = _random_beams(open_world, rng, 200)
    m = sp.vstack([lines] * 3, format="csr")
    clean = np.asarray(m @ truth).ravel()
    stated, scatter = 5.0, 100.0
    sigmas = {}
    for noise in (stated, scatter):
        rec = SmoothReconstruction(open_world, noise_std=stated, weighted=False)
        for i, y in enumerate(clean + rng.normal(0.0, noise, len(clean))):
            rec.add(m[i], float(y))
        rec.solve()
        # the sensor's noise and the model error of NOISE_FLOOR of the RMS reading
        floor = np.hypot(stated, rec.NOISE_FLOOR * np.sqrt(np.mean(rec.values() ** 2)))
        sigmas[noise] = (rec.sigma, floor)
    assert sigmas[stated][0] == pytest.approx(sigmas[stated][1], rel=1e-12)
    sigma, floor = sigmas[scatter]
    assert sigma > 2 * floor and sigma == pytest.approx(scatter, rel=0.2)


def test_std_shrinks_where_beams_cross(small_world):
    rng = np.random.default_rng(3)
    truth = _blob(small_world, (2.0, 2.0, 1.5), 3.0)
    rec = SmoothReconstruction(small_world, noise_std=0.01, weighted=False)
    m = _random_beams(small_world, rng, 40)
    for k in range(m.shape[0]):
        rec.add(m[k], float((m[k] @ truth)[0]))
    s1 = rec.std()
    for k, row in enumerate(_random_beams(small_world, rng, 40)):
        rec.add(row, float((row @ truth)[0]))
    s2 = rec.std()
    assert np.all(s1 > 0) and np.all(np.isfinite(s2))
    assert s2.mean() < s1.mean()


def test_map_prior_estimate_beats_tikhonov_on_random_beams():
    """On the thesis' centred sphere at 400 random beams, both the unweighted and the
    weighted prior map far better than the thesis' Tikhonov (r = 1)."""
    from swarm.estimate import Reconstruction

    world = build_world(map_heights("M0-0"), (20.0, 20.0, 10.0), 1.0)
    truth = world.truth_state(plume("centred"))
    m = _random_beams(world, np.random.default_rng(11), 400)
    recs = [Reconstruction(world.n_state, 1.0), SmoothReconstruction(world, weighted=False),
            SmoothReconstruction(world)]
    for r in recs:
        for k in range(m.shape[0]):
            r.add(m[k], float((m[k] @ truth)[0]))
    tik, plain, weighted = (plume_error(r.solve(), truth) for r in recs)
    assert plain < 0.75 * tik and weighted < 0.75 * tik


def test_readings_within_the_noise_find_no_gas_and_leave_the_prior_unweighted(small_world):
    """Pure noise (no gas on any beam): the first pass finds nothing above DETECT sigma, so
    the estimate is not weighted by its own noise; a plume on the same beams is found."""
    rng = np.random.default_rng(7)
    m = _random_beams(small_world, rng, 80)
    noise = rng.normal(0.0, 0.05, m.shape[0])
    empty = SmoothReconstruction(small_world, noise_std=0.05, weighted=True)
    gas = SmoothReconstruction(small_world, noise_std=0.05, weighted=True)
    truth = _blob(small_world, (2.0, 2.0, 1.5), 3.0)
    for k in range(m.shape[0]):
        empty.add(m[k], noise[k])
        gas.add(m[k], float((m[k] @ truth)[0]) + noise[k])
    empty.solve(), gas.solve()
    assert not empty.detected and np.all(empty.weights == 1.0)
    assert gas.detected and gas.weights.min() < gas.weights.max()


def test_the_prior_inverse_is_cached_on_disk_and_a_damaged_cache_is_recomputed(small_world, tmp_path,
                                                                              monkeypatch):
    from swarm.estimate import SmoothPrior

    monkeypatch.setenv("PLUME_SWARM_CACHE", str(tmp_path / "cache"))
    first = SmoothPrior(small_world, 4.0).a_inv
    (cached,) = (tmp_path / "cache").glob("a_inv-*.npy")
    assert np.allclose(np.asarray(first) @ SmoothPrior(small_world, 4.0).a.toarray(), np.eye(first.shape[0]))
    assert np.array_equal(SmoothPrior(small_world, 4.0).a_inv, first)      # read back, bit for bit
    assert not list((tmp_path / "cache").glob(".*.tmp"))
    cached.write_bytes(cached.read_bytes()[:100])                           # truncated
    assert np.array_equal(SmoothPrior(small_world, 4.0).a_inv, first)
    other = SmoothPrior(small_world, 2.0).a_inv                             # another prior, another file
    assert len(list((tmp_path / "cache").glob("a_inv-*.npy"))) == 2 and not np.allclose(other, first)
    monkeypatch.setenv("PLUME_SWARM_CACHE", "/proc/no-such-place")          # not writable: computed
    assert np.array_equal(SmoothPrior(small_world, 4.0).a_inv, first)


def test_the_prior_cache_evicts_the_least_recently_used_inverse_beyond_its_cap(small_world, tmp_path,
                                                                               monkeypatch):
    """``$PLUME_SWARM_CACHE_GB`` caps the cache: a new inverse that takes it over the cap
    deletes the one used longest ago, not the one just read; a bad cap is a one-line error."""
    import os

    from swarm.errors import InputError
    from swarm.estimate import SmoothPrior

    cache = tmp_path / "cache"
    monkeypatch.setenv("PLUME_SWARM_CACHE", str(cache))
    a = np.array(SmoothPrior(small_world, 4.0).a_inv)
    b = np.array(SmoothPrior(small_world, 2.0).a_inv)
    (fa,), (fb,) = ([f for f in cache.glob("a_inv-*.npy") if np.array_equal(np.load(f), x)] for x in (a, b))
    os.utime(fa, (1, 1)), os.utime(fb, (2, 2))            # a used first, b after it
    SmoothPrior(small_world, 4.0).a_inv                    # reading a makes b the oldest
    monkeypatch.setenv("PLUME_SWARM_CACHE_GB", str(2.5 * fa.stat().st_size / 1e9))
    SmoothPrior(small_world, 3.0).a_inv                    # a third: over the cap by one
    left = sorted(cache.glob("a_inv-*.npy"))
    assert len(left) == 2 and fa in left and fb not in left
    monkeypatch.setenv("PLUME_SWARM_CACHE_GB", "lots")
    with pytest.raises(InputError, match="PLUME_SWARM_CACHE_GB='lots', expected a size in GB"):
        SmoothPrior(small_world, 1.0).a_inv


def test_aggregates_lie_in_one_cube_each_and_never_reach_across_an_obstacle():
    """A one-voxel wall at x = 4 cuts 3 x 3 x 3 cubes (f = 3, forced by the column limit)
    in two: every aggregate is one face-connected piece of one cube's free voxels, none has
    voxels on both sides of the wall, and each voxel is in exactly one."""
    from scipy.sparse.csgraph import connected_components

    from swarm.estimate import _neighbour_pairs, aggregation_basis

    h = np.zeros((90, 90))
    h[:, 40:50] = 4.0
    world = build_world(h, (9.0, 9.0, 4.0), 1.0)
    basis, f = aggregation_basis(world, max_columns=40)
    assert f == 3 and basis.shape[1] <= 40
    assert np.array_equal(np.diff(basis.indptr), np.ones(world.n_state)) and np.all(basis.data == 1)
    label = basis.indices
    z, y, x = np.unravel_index(world.voxel_of_state, world.shape)
    tails, heads = _neighbour_pairs(world)
    cubes = {(a // f, b // f, c // f) for a, b, c in zip(z, y, x)}
    assert basis.shape[1] > len(cubes)          # the wall splits the cubes it runs through
    for k in range(basis.shape[1]):
        mine = np.flatnonzero(label == k)
        assert len({(a // f, b // f, c // f) for a, b, c in zip(z[mine], y[mine], x[mine])}) == 1
        assert not ((x[mine] < 4).any() and (x[mine] > 4).any())
        inside = np.isin(tails, mine) & np.isin(heads, mine)
        sub = sp.csr_matrix((np.ones(inside.sum()), (tails[inside], heads[inside])),
                            shape=(world.n_state, world.n_state))[mine][:, mine]
        assert connected_components(sub, directed=False)[0] == 1


def test_the_prior_variance_the_basis_leaves_out_matches_the_exact_difference(small_world, monkeypatch):
    """``diag(A^-1 - P (P^T A P)^-1 P^T)`` from 64 random probes, against the dense exact
    one on a world small enough to invert: within 35 % in the median, never negative."""
    from swarm import estimate

    monkeypatch.setattr(estimate, "DENSE_MAX_STATE", 100)
    prior = estimate.SmoothPrior(small_world, 4.0)
    assert prior.basis is not None and prior.basis.shape[1] <= 100
    p = prior.basis.toarray()
    exact = np.diag(np.linalg.inv(prior.a.toarray()) - p @ np.linalg.inv(p.T @ prior.a.toarray() @ p) @ p.T)
    est = prior.unresolved_variance()
    assert np.all(est >= 0) and np.all(exact > 0)
    assert np.median(np.abs(est - exact) / exact) < 0.35


def test_above_the_dense_limit_the_mission_estimates_and_plans_in_the_aggregation_basis(monkeypatch):
    """With the dense limit below the thesis area's 3924 voxels (as a 0.5 m world is above
    the real one), a 3-minute default mission on M0-0 / centred plans and estimates in 2 m
    aggregates: it maps (the error falls well below 1), its Sigma is the aggregates' (one
    row per aggregate, not per voxel), and its std is finite and positive."""
    from sim.fastsim import FastSim
    from swarm import estimate
    from swarm.build import build
    from swarm.config import load_mission_config

    monkeypatch.setattr(estimate, "DENSE_MAX_STATE", 1500)
    monkeypatch.setattr(estimate, "_PRIORS", {})
    setup = build(load_mission_config(None, ["max_mission_time_s=180", "beams=100000"]))
    sim = FastSim(setup)
    summary = sim.run()
    planner = next(iter(setup.planners.values()))
    r = planner.prior.basis.shape[1]
    assert planner.sigma_cov.shape == (r, r) and r < 1500 < setup.world.n_state
    assert summary["plume_error"] < 0.6, summary["plume_error"]
    std = sim.mission.recon.std()
    assert np.all(np.isfinite(std)) and std.min() > 0 and summary["coverage_2std"] > 0.5
