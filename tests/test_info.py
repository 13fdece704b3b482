"""The information planner: what it buys, what it costs, and that a fleet shares it."""

import numpy as np
import pytest

from swarm.build import build
from swarm.config import load_mission_config
from swarm.plan.strategies import PlanState


@pytest.fixture(scope="module")
def setup():
    cfg = load_mission_config(None, ["scenario.plume=double", "swarm.ugvs=2", "swarm.uavs=2"])
    return build(cfg)


def _random_rows(world, rng, n):
    """``n`` beams from random free rover cells to random free drone voxels (BeamRows)."""
    from swarm.beams import beam_rows

    gy, gx = np.nonzero(world.ugv_free)
    az, ay, ax = np.nonzero(world.uav_free)
    i, j = rng.integers(len(gx), size=n), rng.integers(len(ax), size=n)
    return beam_rows(world, world.centre_m(np.c_[gx[i], gy[i], 0 * i]),
                     world.centre_m(np.c_[ax[j], ay[j], az[j]]))


def _recon_with_beams(setup, n, seed=3):
    """A smooth reconstruction fed ``n`` random beams of the true plume."""
    from swarm.build import load_truth, make_reconstruction

    rng = np.random.default_rng(seed)
    truth = load_truth(setup)
    rec = make_reconstruction(setup)
    rows = _random_rows(setup.world, rng, n)
    for k in np.flatnonzero(rows.valid):
        rec.add(rows.rows[k], float((rows.rows[k] @ truth)[0]))
    rec.solve()
    return rec


def _state(rec, ugv, uav, pending=()):
    return PlanState(rec.x, rec.crossings, np.asarray(ugv, float), np.asarray(uav, float),
                     None, rec, tuple(pending))


def _key(beams):
    return [tuple(np.r_[b.ugv_m, b.uav_m].round(2)) for b in beams]


def test_a_second_pair_is_conditioned_on_the_first_pairs_plan(setup):
    """Two pairs at the same place: planned with one planner, the second pair buys other
    beams than the first; a planner that does not know the first plan repeats it."""
    from swarm.build import make_planner

    rec = _recon_with_beams(setup, 40)
    ugv, uav = setup.ugvs["ugv0"], setup.uavs["uav0"]
    shared = make_planner(setup.cfg, setup.world, setup.travel)
    first = shared.plan(_state(rec, ugv, uav), np.random.default_rng(0), 4)
    second = shared.plan(_state(rec, ugv, uav, first), np.random.default_rng(0), 4)
    blind = make_planner(setup.cfg, setup.world, setup.travel)
    repeat = blind.plan(_state(rec, ugv, uav), np.random.default_rng(0), 4)
    assert _key(repeat) == _key(first)            # same knowledge, same choice
    assert not set(_key(second)) & set(_key(first))


@pytest.mark.parametrize("space", ["beam", "state"])
def test_conditioning_removes_the_information_a_beam_bought(setup, space, monkeypatch):
    """After conditioning on a beam, the same beam's exact gain falls by more than half
    (its own variance is explained), and Sigma stays symmetric positive semi-definite on
    the beam's voxels; with Sigma from either form of the posterior (state space: LAPACK
    returned it in Fortran order, and the in-place fold of the planned beams was lost)."""
    from swarm import estimate
    from swarm.build import make_planner

    if space == "state":
        monkeypatch.setattr("swarm.plan.info.posterior_covariance",
                            lambda *args, out=None: estimate._posterior_state_space(*args))

    rec = _recon_with_beams(setup, 40)
    static = setup.cfg.model_copy(update={"strategy": setup.cfg.strategy.model_copy(update={"sweep": False})})
    p = make_planner(static, setup.world, setup.travel)   # one beam per pick, no fan
    beams = p.plan(_state(rec, setup.ugvs["ugv0"], setup.uavs["uav0"]), np.random.default_rng(0), 1)
    row = beams[0].row
    p._fold()
    before = p.sigma_cov.copy()
    p.condition(row)
    p._fold()
    a = row.toarray().ravel()
    gain = lambda s: float(np.sum((s @ a) ** 2) / (a @ s @ a + p._noise_var))
    # the rank-one update already applied for the planned beam; one more halves it again
    assert gain(p.sigma_cov) < 0.5 * gain(before)
    assert np.allclose(p.sigma_cov, p.sigma_cov.T)
    sub = p.sigma_cov[np.ix_(row.indices, row.indices)]
    assert np.linalg.eigvalsh(sub).min() > -1e-9


def test_info_reaches_0_37_within_6_minutes_of_one_pair_where_best_beam_does_not():
    """M0-0 / centred, one pair, 6 minutes of mission time (kinematic model): the default
    method (sweeps) gets below 0.37; the thesis' best beam with c = 30 stays far above it."""
    from sim.fastsim import FastSim

    base = ["max_mission_time_s=360", "beams=100000"]
    info = FastSim(build(load_mission_config(None, base))).run()
    thesis = FastSim(build(load_mission_config(None, base + [
        "strategy.kind=best_beam", "reconstruction.method=tikhonov", "cost.c=30",
        "reconstruction.traversal=bresenham", "strategy.sweep=false"]))).run()
    assert info["time_limited"] and thesis["time_limited"]
    assert info["time_to_error_s"]["0.37"] is not None and info["plume_error"] < 0.3
    assert thesis["time_to_error_s"]["0.37"] is None and thesis["plume_error"] > 0.6


@pytest.mark.parametrize("plume, noise_std, upper, minutes", [("centred", 100.0, 0.99, 5),
                                                              ("leak_neutral", 20.0, 1.0, 8)])
def test_noisy_beams_map_and_their_two_std_band_covers_the_truth(plume, noise_std, upper, minutes):
    """Noise of 2 % of the median beam value (centred: about 5000 ppm·m, leak_neutral: about 1000),
    5 (centred) or 8 minutes (the leak, found later) of one pair with sweeps: the planner does not stall on repeats while the readings are
    within the noise, the error falls, and the posterior's 2-std band covers at least 85 %
    of the voxels (on centred at most 99 %; the leak's 98 % of empty voxels hold an
    estimate of exactly 0, which any std covers, so there the band is wider: docs/results.md)."""
    from sim.fastsim import FastSim

    rows = []
    summary = FastSim(build(load_mission_config(None, [
        f"max_mission_time_s={60 * minutes}", "beams=100000", f"scenario.plume={plume}",
        f"sensor.noise_std={noise_std}"])), on_beam=rows.append).run()
    assert summary["plume_error"] < 0.5, summary["plume_error"]
    assert 0.85 <= summary["coverage_2std"] <= upper, summary["coverage_2std"]
    # within the plume, where no exact 0 is covered for free, the band is neither
    # overconfident nor vacuous (about 0.95 after an hour: docs/results.md)
    assert 0.7 <= summary["coverage_2std_plume"] <= 0.99, summary["coverage_2std_plume"]
    assert summary["noise_sigma"] >= noise_std      # the sensor's noise is its floor
    # stalled, it measured one cheap beam again and again (1000 beams in 20 minutes)
    tasks = [r for r in rows if r["pattern"] == "info"]
    poses = {tuple(round(r[k], 1) for k in ("ugv_x", "ugv_y", "uav_x", "uav_y", "uav_z")) for r in tasks}
    assert len(tasks) > 20 and len(poses) >= 0.8 * len(tasks), (len(poses), len(tasks))


def test_a_free_swarm_keeps_each_planned_path_with_the_rover_and_drone_it_was_planned_for():
    """The information planner's batch is one path (seconds and sweeps counted from the
    previous beam's poses): in a free swarm of 2 + 2 every beam of a batch goes to the
    rover and drone it was planned for, and none of them stays idle."""
    from sim.fastsim import FastSim

    sim = FastSim(build(load_mission_config(None, ["beams=100000", "max_mission_time_s=60", "swarm.mode=free",
                                                   "swarm.ugvs=2", "swarm.uavs=2"])))
    queued, orig = [], sim.mission.fleet.queue

    def queue(beam, ugv_id, uav_id, est):
        task = orig(beam, ugv_id, uav_id, est)
        queued.append((task.batch_id, ugv_id, uav_id))
        return task
    sim.mission.fleet.queue = queue
    summary = sim.run()
    combos = {}
    for batch, ugv, uav in queued:
        combos.setdefault(batch, set()).add((ugv, uav))
    assert len(combos) >= 5 and all(len(c) == 1 for c in combos.values()), combos
    used = set().union(*combos.values())
    assert {u for u, _ in used} == {"ugv0", "ugv1"} and {a for _, a in used} == {"uav0", "uav1"}
    assert summary["plume_error"] < 0.9  # after one minute; 0.67 when written


def test_a_free_swarms_rover_keeps_its_drone_while_that_drone_is_free_when_the_rover_is():
    """A batch cannot start before its rover's queue ends; a drone idle sooner elsewhere
    gains nothing, and taking it broke the sweeps of the drone the rover had (4 + 4 over 45
    s: two rovers changed drones twice each). With no battery swap due, each rover plans
    every batch with the drone that started above it."""
    from sim.fastsim import FastSim

    sim = FastSim(build(load_mission_config(None, ["beams=100000", "max_mission_time_s=45", "swarm.mode=free",
                                                   "swarm.ugvs=4", "swarm.uavs=4"])))
    queued, orig = [], sim.mission.fleet.queue

    def queue(beam, ugv_id, uav_id, est):
        queued.append((ugv_id, uav_id))
        return orig(beam, ugv_id, uav_id, est)
    sim.mission.fleet.queue = queue
    summary = sim.run()
    assert summary["battery_swaps"] == 0 and len(queued) >= 40
    assert set(queued) == {(f"ugv{i}", f"uav{i}") for i in range(4)}


def test_a_coarse_start_plans_in_2_m_aggregates_until_the_readings_number_them():
    """strategy.coarse_start: with 40 readings the planner's Sigma is over the aggregates of
    2 m cubes (one row each); once the readings outnumber the aggregates it is rebuilt over
    every voxel, the reconstruction's own prior, and stays there."""
    from swarm.build import make_planner

    cfg = load_mission_config(None, ["strategy.coarse_start=true"])
    setup = build(cfg)
    planner = make_planner(cfg, setup.world, setup.travel)
    ugv, uav = setup.ugvs["ugv0"], setup.uavs["uav0"]
    rec = _recon_with_beams(setup, 40)
    planner.plan(_state(rec, ugv, uav), np.random.default_rng(0), 4)
    r = planner.prior.basis.shape[1]
    assert planner.prior.cube == 2 and planner.sigma_cov.shape == (r, r) and r < setup.world.n_state
    many = _recon_with_beams(setup, r + 200)
    assert many.n_beams >= r
    planner.plan(_state(many, ugv, uav), np.random.default_rng(0), 4)
    n = setup.world.n_state
    assert planner.prior is many.prior and planner.sigma_cov.shape == (n, n)


def test_a_voxel_no_beam_crossed_takes_its_neighbours_prior_scale_in_the_planner(open_world):
    """The planner's scale of a voxel no beam has crossed is the largest in its 3 x 3 x 3
    neighbourhood (a ground voxel beside a leak source reads as known otherwise); crossed
    voxels, and every voxel once all are crossed, keep the estimate's scale."""
    import scipy.sparse as sp

    from swarm.beams import beam_rows
    from swarm.plan.info import unseen_scaled

    w = open_world
    d = np.full(w.n_state, 0.05)
    source = w.state_of_voxel[w.flat(np.array([10, 10, 1]))]
    d[source] = 1.0
    rows = beam_rows(w, w.centre_m(np.array([[10, 10, 0]])), w.centre_m(np.array([[10, 10, 9]])))
    row = rows.rows[0]
    out = unseen_scaled(w, d, row)
    crossed = np.asarray(abs(row).sum(axis=0)).ravel() > 0
    assert crossed[source] and out[source] == 1.0
    beside = [w.state_of_voxel[w.flat(np.array(ijk))] for ijk in ([11, 10, 0], [9, 9, 2], [10, 11, 1])]
    assert all(not crossed[k] and out[k] == 1.0 for k in beside)
    far = w.state_of_voxel[w.flat(np.array([13, 10, 1]))]
    seen_rms = np.sqrt(np.mean(d[crossed] ** 2))
    assert out[far] == pytest.approx(seen_rms) and seen_rms > 0.05
    assert np.array_equal(out[crossed], d[crossed])
    everywhere = sp.csr_matrix(np.ones((1, w.n_state)))
    assert np.array_equal(unseen_scaled(w, d, everywhere), d)


def test_a_voxel_no_beam_crossed_is_worth_less_the_more_empty_voxels_were_crossed(open_world):
    """Far from every crossed voxel, an uncrossed one takes the root-mean-square scale of the
    crossed: the search for a second source fades as beams cross empty air."""
    import scipy.sparse as sp

    from swarm.beams import beam_rows
    from swarm.plan.info import unseen_scaled

    w = open_world
    d = np.full(w.n_state, 0.05)
    d[w.state_of_voxel[w.flat(np.array([10, 10, 1]))]] = 1.0
    far = w.state_of_voxel[w.flat(np.array([2, 18, 1]))]
    through_gas = beam_rows(w, w.centre_m(np.array([[10, 10, 0]])), w.centre_m(np.array([[10, 10, 9]]))).rows
    empty = beam_rows(w, w.centre_m(np.array([[14, 2, 0]] * 5)),
                      w.centre_m(np.array([[14, 17, z] for z in range(1, 6)]))).rows
    one = unseen_scaled(w, d, through_gas)[far]
    more = unseen_scaled(w, d, sp.vstack([through_gas, empty]).tocsr())[far]
    assert 0.05 < more < one
    assert one == pytest.approx(np.sqrt(np.mean(d[np.asarray(abs(through_gas).sum(axis=0)).ravel() > 0] ** 2)))


def test_gas_crossed_again_and_again_does_not_raise_what_an_uncrossed_voxel_is_worth(open_world):
    """The crossed voxels are weighted by 1 / their crossings (Horvitz-Thompson): the same
    crossed voxels, with the gas crossed five times instead of once, make a far uncrossed
    voxel worth less, not the same as a plain mean over the crossed voxels would."""
    import scipy.sparse as sp

    from swarm.beams import beam_rows
    from swarm.plan.info import unseen_scaled

    w = open_world
    d = np.full(w.n_state, 0.05)
    d[w.state_of_voxel[w.flat(np.array([10, 10, 1]))]] = 1.0
    far = w.state_of_voxel[w.flat(np.array([2, 18, 1]))]
    through_gas = beam_rows(w, w.centre_m(np.array([[10, 10, 0]])), w.centre_m(np.array([[10, 10, 9]]))).rows
    empty = beam_rows(w, w.centre_m(np.array([[14, 2, 0]])), w.centre_m(np.array([[14, 17, 3]]))).rows
    once = unseen_scaled(w, d, sp.vstack([through_gas, empty]).tocsr())[far]
    again = unseen_scaled(w, d, sp.vstack([through_gas] * 5 + [empty]).tocsr())[far]
    assert 0.05 < again < 0.9 * once


def _empty_readings(setup, n, seed=5):
    """A smooth reconstruction fed ``n`` random beams that miss the plume, each reading 0."""
    from swarm.build import load_truth, make_reconstruction

    rng = np.random.default_rng(seed)
    truth = load_truth(setup)
    rec = make_reconstruction(setup)
    while rec.n_beams < n:
        rows = _random_rows(setup.world, rng, 1)
        if rows.valid[0] and float((rows.rows[0] @ truth)[0]) == 0.0:
            rec.add(rows.rows[0], 0.0)
    rec.solve()
    return rec


def test_before_any_gas_two_pairs_search_different_cells_and_none_an_empty_beam_crossed():
    """No reading has shown gas: the first pair's leg crosses cells that neither the empty
    readings nor any planned leg crossed; the second pair, planned after it with the same
    planner, flies elsewhere and crosses other new cells. Sigma is not built meanwhile."""
    from swarm.build import make_planner

    cfg = load_mission_config(None, ["swarm.ugvs=2", "swarm.uavs=2", "strategy.search=true"])
    setup = build(cfg)
    planner = make_planner(cfg, setup.world, setup.travel)
    rec = _empty_readings(setup, 30)
    assert not rec.detected
    ugv, uav = setup.ugvs["ugv0"], setup.uavs["uav0"]
    first = planner.plan(_state(rec, ugv, uav), np.random.default_rng(0), 4)
    after_first = planner._closed.copy()
    empty = np.zeros_like(after_first)
    empty[planner._crossed_cells(rec.matrix())[1]] = True
    assert (after_first >= empty).all() and after_first.sum() > empty.sum()
    assert len(first) == 1 and planner._searching and planner.sigma_cov is None
    assert planner.lookahead == 0       # a search leg is planned once the rover is done
    closed_first = planner._closed.sum()
    second = planner.plan(_state(rec, ugv, uav, first), np.random.default_rng(0), 4)
    assert _key(second) != _key(first)
    assert planner._closed.sum() > closed_first
    # the first leg flies out across the area, not a short beam by the rover
    assert np.linalg.norm(first[0].uav_m - np.asarray(uav)) > 4.0


def test_the_search_ends_at_the_first_reading_that_shows_gas(setup):
    """Once the reconstruction sees gas (a reading above 3 sigma), the planner builds Sigma
    under the weighted prior and plans its usual batch of A-optimal beams."""
    from swarm.build import make_planner

    cfg = setup.cfg.model_copy(update={"strategy": setup.cfg.strategy.model_copy(update={"search": True})})
    planner = make_planner(cfg, setup.world, setup.travel)
    assert planner._searching
    ugv, uav = setup.ugvs["ugv0"], setup.uavs["uav0"]
    rec = _recon_with_beams(setup, 40)
    assert rec.detected
    beams = planner.plan(_state(rec, ugv, uav), np.random.default_rng(0), 4)
    assert not planner._searching and planner.sigma_cov is not None and len(beams) == 4
    assert planner.lookahead == 1
