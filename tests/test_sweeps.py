"""Sweeps: readings while the drone flies, their fan in the planner, and their algebra."""

import math

import msgpack
import numpy as np
import pytest
import scipy.sparse as sp

from sim.fastsim import FastSim
from swarm import protocol
from swarm.errors import InputError
from swarm.beams import beam_rows
from swarm.build import build
from swarm.config import load_mission_config
from swarm.sensors import SPECS, line_of_sight_rate_dps, sample_times, sweep_window_s, sweep_windows
from tests.conftest import StubInstrument

SHORT = ["scenario.plume=double", "max_mission_time_s=60", "beams=100000"]


def test_windows_and_reading_times():
    w = sweep_windows(10.0, 11.0, 0.25)
    assert np.allclose(w, [10.25, 10.5, 10.75, 11.0])
    assert len(sweep_windows(0.0, 0.2, 0.25)) == 0
    t = sample_times(10.25, 0.25, SPECS["rlgd100"])         # 10 Hz: two readings in 0.25 s
    assert np.allclose(t, [10.0625, 10.1875])
    assert len(sample_times(1.0, 0.25, SPECS["u10"])) == 10  # 40 Hz


def test_sweep_window_follows_the_device_and_the_drone():
    cfg = load_mission_config(None, [])
    assert cfg.strategy.sweep                                    # on by default
    assert sweep_window_s(cfg) == pytest.approx(0.5 * cfg.world.voxel_m / cfg.uav.speed_mps)
    slow = load_mission_config(None, ["sensor.spec=ici"])       # 0.5 s response: the floor
    assert sweep_window_s(slow) == pytest.approx(0.5)
    assert sweep_window_s(load_mission_config(None, ["strategy.sweep=false"])) is None


def test_line_of_sight_rate():
    # 2 m/s across the line of sight at 2 m: 1 rad/s
    rate = line_of_sight_rate_dps(np.zeros(3), np.array([2.0, -0.01, 0.0]), np.array([2.0, 0.01, 0.0]), 0.01)
    assert rate == pytest.approx(math.degrees(1.0), rel=1e-3)
    assert line_of_sight_rate_dps(np.zeros(3), np.array([1.0, 0, 0]), np.array([3.0, 0, 0]), 1.0) == 0.0


def _run(*overrides, spy=None):
    rows = []
    sim = FastSim(build(load_mission_config(None, SHORT + list(overrides))), on_beam=rows.append)
    if spy is not None:
        read = sim.sensor.read_window

        def recorded(ugv_m, samples, time_s=0.0):
            out = read(ugv_m, samples, time_s)
            spy.append((np.array(ugv_m), np.array(samples), out[0]))
            return out

        sim.sensor.read_window = recorded
    return sim, sim.run(), rows


def test_fast_sim_sweep_readings_are_beams_between_the_true_poses():
    """A sweep reading is the mean of the true columns at the drone's sample positions in
    its window, from where the rover stands for its task; it is reported at the window's
    middle, between the samples; without sweeps there are none."""
    spy = []
    sim, summary, rows = _run(spy=spy)
    sweeps = [r for r in rows if r["pattern"] == "sweep"]
    tasks = [r for r in rows if r["pattern"] == "info"]
    assert len(sweeps) > 3 * len(tasks) > 0
    assert len(spy) == len(sweeps)            # every window read is a beam (no lost track here)
    world, truth = sim.setup.world, sim.truth
    bg = sim.cfg.sensor.background_ppm
    for r, (ugv, samples, value) in zip(sweeps, spy):
        rows_k = beam_rows(world, np.repeat(ugv[None], len(samples), axis=0), samples, "exact")
        columns = rows_k.rows @ truth + bg * rows_k.length_m
        assert value == pytest.approx(float(columns.mean()), rel=1e-12)
        assert r["value"] == pytest.approx(value, abs=1e-6)
        uav = np.array([r["uav_x"], r["uav_y"], r["uav_z"]])
        assert np.all(uav >= samples.min(axis=0) - 1e-9) and np.all(uav <= samples.max(axis=0) + 1e-9)
        assert np.allclose(ugv, [r["ugv_x"], r["ugv_y"], r["ugv_z"]])
        nxt = next((t for t in tasks if t["time_s"] >= r["time_s"]), None)
        if nxt is not None:   # the rover stands where its task's own reading has it
            assert np.allclose(ugv, [nxt["ugv_x"], nxt["ugv_y"], nxt["ugv_z"]], atol=1e-6)
    _, _, static = _run("strategy.sweep=false")
    assert static and all(r["pattern"] != "sweep" for r in static)


def test_the_estimate_models_a_sweep_reading_as_the_mean_of_its_device_readings_beams():
    """Each recorded sweep beam is the mean of the beams to the drone's positions at the
    device readings the reading averages, so the true plume fits every noise-free reading
    to rounding. Modelled as the one beam to the window's middle they do not fit (held-out
    H29: up to 558 ppm·m, a third of a reading; docs/results.md), and the estimate fitted
    that error as gas."""
    sim, summary, rows = _run("sensor.noise_std=0", "sensor.noise_rel=0")
    assert sum(r["pattern"] == "sweep" for r in rows) > 100
    recon = sim.mission.recon
    truth_columns = recon.matrix() @ sim.truth
    assert np.allclose(truth_columns, recon.values(), rtol=1e-9, atol=1e-6)
    mid = beam_rows(sim.setup.world, np.array([[r["ugv_x"], r["ugv_y"], r["ugv_z"]] for r in rows]),
                    np.array([[r["uav_x"], r["uav_y"], r["uav_z"]] for r in rows]), "exact")
    off = np.abs(mid.rows @ sim.truth - recon.values())
    assert off.max() > 1.0          # the window's middle alone does not fit them


def test_a_pan_tilt_too_slow_to_follow_loses_the_sweep_readings_across_the_line_of_sight():
    """At 0.01 deg/s only a drone flying along the line of sight (no slew) can be read."""
    _, default, rows = _run()
    _, slow, slow_rows = _run("sensor.track_rate_dps=0.01")
    assert slow["readings_invalid"].get("lost_track", 0) > 0
    assert not default["readings_invalid"].get("lost_track", 0)
    n = lambda rs: sum(r["pattern"] == "sweep" for r in rs)
    assert n(slow_rows) < 0.5 * n(rows)


def test_fan_gain_lies_between_its_best_beam_and_the_sum_of_its_beams():
    """The joint A-optimal gain of a beam and its fan (swarm.plan.info) is at least the
    beam's own and at most the sum of the single gains (information is submodular)."""
    setup = build(load_mission_config(None, ["scenario.plume=double"]))
    from swarm.build import make_planner

    p = make_planner(setup.cfg, setup.world, setup.travel)
    from tests.test_info import _recon_with_beams, _state

    rec = _recon_with_beams(setup, 40)
    p._rebuild(_state(rec, setup.ugvs["ugv0"], setup.uavs["uav0"]))
    world = setup.world
    ugv = np.array(setup.ugvs["ugv0"], float)
    ends = np.array([[8.5, 8.5, 4.5], [10.5, 12.5, 5.5], [12.5, 16.5, 6.5], [14.5, 20.5, 6.5]])
    rows = beam_rows(world, np.repeat(ugv[None], 4, axis=0), ends, "exact").rows
    noise = np.array([2.0, 2.0, 2.0])
    single = []
    for i, mult in enumerate([1.0, *noise]):
        a = rows[i].toarray().ravel()
        u = p.sigma_cov @ a
        single.append(float(u @ u / (a @ u + p._noise_var * mult)))
    rows = rows.tocsr()
    us = p.sigma_cov @ rows.toarray().T
    joint = p._joint_gain(np.asarray(rows @ us), us, p._noise_var * np.r_[1.0, noise])
    assert single[0] < joint <= sum(single) * (1 + 1e-9)


def test_posterior_covariance_is_the_same_in_beam_and_state_space():
    from swarm.estimate import _posterior_beam_space, _posterior_state_space, smooth_prior

    setup = build(load_mission_config(None, []))
    world, rng = setup.world, np.random.default_rng(0)
    prior = smooth_prior(world, 4.0)
    m = 60
    g = np.c_[rng.uniform(1, 39, (m, 2)), np.full(m, 0.5)]
    a = np.c_[rng.uniform(1, 39, (m, 2)), rng.uniform(3, 8, m)]
    rows = beam_rows(world, g, a, "exact")
    d = rng.uniform(0.5, 2.0, world.n_state)
    md = (rows.rows[rows.valid] @ sp.diags(d)).tocsr()
    beam = _posterior_beam_space(prior, md, d, 0.7, 0.3)
    state = _posterior_state_space(prior, md, d, 0.7, 0.3)
    assert np.abs(beam - state).max() <= 1e-9 * np.abs(state).max()


def test_a_measurement_without_the_sweep_field_decodes_as_a_task_reading():
    """Senders from before sweeps leave the field out; the message still decodes."""
    body = [protocol.SCHEMA_VERSION, "Measurement", "tdlas_ugv0", 1, 3, "ugv0", "uav0", [1.0, 2.0, 0.5],
            [3.0, 4.0, 5.0], 12.5, True, 4.0]
    msg = protocol.decode(protocol.Measurement, msgpack.packb(body))
    assert msg.sweep is False
    again = protocol.decode(protocol.Measurement, protocol.encode(msg))
    assert again == msg
    with pytest.raises(InputError, match="sweep"):
        protocol.decode(protocol.Measurement, msgpack.packb([*body, "yes"]))


class _WindowCounter(StubInstrument):
    """A simulated TDLAS that reads 1 ppm·m everywhere and counts its sweep windows."""

    name = "counter"

    def __init__(self):
        self.windows = []

    def read_window(self, ugv_id, uav_id, ugv_m, uav_samples_m, uav_mid_m, time_s, wall_window=None):
        self.windows.append(time_s)
        return super().read_window(ugv_id, uav_id, ugv_m, uav_samples_m, uav_mid_m, time_s, wall_window)


@pytest.mark.parametrize("task_first", [True, False], ids=["task-first", "arrival-first"])
async def test_the_sensor_agent_sweeps_whichever_comes_first_the_task_or_its_rovers_arrival(tmp_path, task_first):
    """A rover already at its cell reports its arrival within milliseconds of the goal, so
    on a loaded machine the task can reach the sensor agent after it: the sweep must start
    in both orders (in the second it did not, and a 17.8 m leg gave no sweep reading)."""
    import asyncio
    import time

    from agents.base import MissionClock
    from agents.sensor import SensorAgent
    from swarm.bus import Bus, open_session, zenoh_config

    session = open_session(zenoh_config("peer"))
    bus = Bus(session, asyncio.get_running_loop())
    keys = protocol.Keys(f"sweep_order_{task_first}")
    tdlas = _WindowCounter()
    agent = SensorAgent("tdlas_ugv0", "ugv0", bus, keys, tdlas, 0.0, MissionClock(), tmp_path,
                        sweep=(0.1, SPECS["ideal"], 1000.0))
    run = asyncio.create_task(agent.run(asyncio.Event()))
    put = lambda key, msg: bus.put(key, protocol.encode(msg))  # noqa: E731
    try:
        await asyncio.sleep(0.5)  # subscribed
        epoch, speedup = time.time(), 1.0
        put(keys.control(), protocol.Control("start", epoch, speedup, 0.0))
        rover, drone = (2.5, 2.5, 0.5), (2.5, 8.5, 5.5)
        put(keys.status("uav", "uav0"), protocol.Status("uav0", 0, "arrived", drone, 1.0, "", 0.0))
        task = (keys.task("ugv0"), protocol.Task(1, 0, "ugv0", "uav0", rover, (12.5, 8.5, 5.5), "info", 0.0))
        arrival = (keys.status("ugv", "ugv0"), protocol.Status("ugv0", 1, "arrived", rover, 1.0, "", 0.0))
        for key, msg in ([task, arrival] if task_first else [arrival, task]):
            put(key, msg)
            await asyncio.sleep(0.05)
        for k in range(40):  # the drone flies 0.1 m per 25 ms towards its goal
            now = (time.time() - epoch) * speedup
            put(keys.state("uav", "uav0"), protocol.VehicleState("uav0", "uav", now, (2.5 + 0.1 * k, 8.5, 5.5), 0.0,
                                                                "moving", 1, 0.1 * k, 100.0))
            await asyncio.sleep(0.025)
        for _ in range(100):  # a loaded machine delivers late
            if len(tdlas.windows) >= 3:
                break
            await asyncio.sleep(0.05)
        assert len(tdlas.windows) >= 3, tdlas.windows
        assert not run.done()
    finally:
        run.cancel()
        bus.close()
        session.close()
