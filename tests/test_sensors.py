"""Sensor specifications against their datasheets (swarm/sensors.py, sim/tdlas.py), and the
ambient background: added by the sensor, removed by the reconstruction (swarm/ambient.py)."""

import numpy as np
import pytest

from sim.fastsim import FastSim
from sim.tdlas import SimTDLAS, return_lost_probability
from swarm.build import build, load_truth
from swarm.config import load_mission_config
from swarm.sensors import SPECS, noise_std_ppm_m, samples_per_reading
from tests.conftest import THESIS

UGV, UAV = np.array([2.5, 10.5, 0.5]), np.array([17.5, 10.5, 9.5])  # through the centred sphere


@pytest.fixture(scope="module")
def setup():
    return build(load_mission_config(None, list(THESIS)))


def sensor(setup, spec, seed=0, truth=None, background=1.9, dwell_s=1.0):
    truth = load_truth(setup) if truth is None else truth
    return SimTDLAS(setup.world, truth, "bresenham", "matched", 100.0, 0.0,
                    np.random.default_rng(seed), spec, background, dwell_s)


@pytest.mark.parametrize("name", ["rlgd100", "ici", "u10"])
def test_each_spec_matches_its_datasheet(setup, name):
    spec = SPECS[name]
    s0 = sensor(setup, name)
    true, length = s0.column(UGV, UAV)
    assert length < spec.max_range_m and spec.min_ppm_m < true < spec.max_ppm_m
    # the gain error: drawn once per sensor, uniform within the accuracy, mean 1
    gains = np.array([sensor(setup, name, seed).gain for seed in range(400)])
    assert np.all(np.abs(gains - 1) <= spec.accuracy) and abs(gains.mean() - 1) < 0.01
    assert gains.std() == pytest.approx(spec.accuracy / np.sqrt(3), rel=0.1)
    # one sensor's readings: mean = gain x column, noise as the spec implies, quantised
    readings = np.array([s0.read(UGV, UAV) for _ in range(3000)], dtype=object)
    kept = readings[:, 1] == None  # noqa: E711
    values = readings[kept, 0].astype(float)
    n = samples_per_reading(spec, 1.0)
    assert n == max(1, int(1.0 / spec.response_s))
    # a beam reading is lost only when every one of its n device readings is
    lost = return_lost_probability(length, spec.max_range_m) ** n
    assert set(readings[~kept, 1]) <= {"no_return"}
    assert 1 - kept.mean() == pytest.approx(lost, abs=4 * np.sqrt(lost / 3000) + 1e-3)
    assert values.mean() == pytest.approx(s0.gain * true, abs=0.1)
    assert values.std() == pytest.approx(noise_std_ppm_m(spec, 1.0), rel=0.25)
    # quantised: each device reading a whole step, so n times the mean is whole (a lost
    # device reading leaves fewer in the mean: only readings with all n kept are checked)
    assert np.mean(np.isclose(values * n, np.round(values * n))) > 0.9


def test_saturation_and_below_range_are_causes_never_values(setup):
    truth = load_truth(setup)
    big = sensor(setup, "rlgd100", truth=truth * 20)   # 20 000 ppm: above 9999 ppm·m
    assert {big.read(UGV, UAV) for _ in range(50)} == {(None, "saturated")}
    empty = sensor(setup, "rlgd100", truth=np.zeros_like(truth), background=0.0)
    assert {empty.read(UGV, UAV) for _ in range(50)} == {(None, "below_range")}  # 0 < 1 ppm·m
    # (the area's longest beam, 28 m, is within every device's distance; the ici's starts at 0.5 m)
    ici = sensor(setup, "ici")
    assert ici.read(UGV, UGV + [0, 0, 0.3]) == (None, "out_of_range")
    assert ici.read(UGV, UGV + [0, 0, 0.6])[1] is None


def test_missed_returns_grow_with_range(setup):
    assert return_lost_probability(0.0, 30.0) == 0.0
    p = [return_lost_probability(r, 30.0) for r in (5, 15, 30)]
    assert p[0] < p[1] < p[2] == pytest.approx(1 - np.exp(-1))
    # the u10 takes 40 readings per second-long dwell: a lost one is left out of the mean
    s = sensor(setup, "u10")
    assert s.samples == 40


def test_the_reconstructions_noise_follows_from_the_spec():
    assert noise_std_ppm_m(SPECS["ideal"], 1.0) == 0.0
    assert noise_std_ppm_m(SPECS["ideal"], 1.0, 0.25) == 0.25
    # rlgd100: 10 readings per second, each of 1 ppm·m noise and a 1 ppm·m step
    assert noise_std_ppm_m(SPECS["rlgd100"], 1.0) == pytest.approx(np.sqrt((1 + 1 / 12) / 10))
    setup = build(load_mission_config(None, ["sensor.spec=ici"]))
    from swarm.build import make_reconstruction
    assert make_reconstruction(setup).noise_std == pytest.approx(np.sqrt((1 + 1 / 12) / 2))


def run(*sets):
    sim = FastSim(build(load_mission_config(None, [*THESIS, "beams=120", "strategy.kind=random", *sets])))
    return sim.run(), sim


def test_the_known_background_is_removed():
    with_bg, sim = run()
    without, _ = run("sensor.background_ppm=0")
    assert with_bg["background_ppm"] == 1.9
    assert with_bg["plume_error"] == pytest.approx(without["plume_error"], abs=1e-6)
    wrong, _ = run("sensor.background_ppm=0", "sensor.background=known", "scenario.peak_ppm=1000")
    assert wrong["plume_error"] == pytest.approx(without["plume_error"], abs=1e-6)


@pytest.mark.parametrize("method", ["tikhonov", "smooth"])
def test_the_background_is_estimated_as_one_more_unknown(method):
    sets = [f"reconstruction.method={method}"] + (["strategy.kind=random"] if method == "smooth" else [])
    known, _ = run(*sets)
    est, sim = run(*sets, "sensor.background=estimate", "sensor.background_ppm=5.0")
    assert est["background_ppm"] == pytest.approx(5.0, rel=0.1)
    assert est["plume_error"] < known["plume_error"] + 0.02


def test_noise_relative_to_the_median_beam_is_resolved_to_ppm_m_by_build():
    """sensor.noise_rel: 2 % of the median of the random beams that cross the plume. On
    centred (a 4 m sphere of 1000 ppm: chords up to 8000 ppm·m) that median is some 5000;
    on a leak, whose peak is as high but whose gas is thin, a tenth of that. build() adds it
    to noise_std, and the readings then scatter by it."""
    from swarm.build import median_beam_ppm_m
    from swarm.errors import InputError

    medians = {}
    for plume in ("centred", "leak_neutral"):
        setup = build(load_mission_config(None, [*THESIS, f"scenario.plume={plume}", "sensor.noise_std=5",
                                                 "sensor.noise_rel=0.02"]))
        medians[plume] = median_beam_ppm_m(setup.world, load_truth(setup), setup.cfg.sensor.beam_range_m)
        assert setup.cfg.sensor.noise_std == pytest.approx(5 + 0.02 * medians[plume])
        assert setup.cfg.sensor.noise_rel == 0.0        # resolved once: an agent's build adds nothing
    assert 4000 < medians["centred"] < 6000 and 100 < medians["leak_neutral"] < 1000, medians
    from agents.launch import sim_tdlas

    tdlas = sim_tdlas(setup, load_truth(setup), 0)        # the last: leak_neutral
    values = np.array([tdlas.read(UGV, UAV)[0] for _ in range(2000)])
    assert values.std() == pytest.approx(setup.cfg.sensor.noise_std, rel=0.1)
    with pytest.raises(InputError, match="sensor.noise_rel: none of 4000 random beams"):
        median_beam_ppm_m(setup.world, np.zeros(setup.world.n_state), 100.0)
    with pytest.raises(InputError, match="scenario.plume: null, but sensor.noise_rel"):
        build(load_mission_config(None, [*THESIS, "scenario.plume=null", "sensor.noise_rel=0.02"]))
