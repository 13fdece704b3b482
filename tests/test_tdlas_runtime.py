"""runtime.sensor: device: missions whose sensor agents read TDLAS device emulators
(sim/tdlas_device.py) through the driver (agents/drivers/tdlas.py), over TCP and a
pseudo-terminal, on real Zenoh sessions; and a device that fails mid-mission."""

import asyncio
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from agents.launch import run_local, sim_tdlas
from sim.fastsim import FastSim
from sim.tdlas_device import run_emulator
from swarm import protocol
from swarm.build import build, load_truth
from swarm.bus import Bus, open_session, zenoh_config
from swarm.config import load_mission_config
from swarm.runlog import read_beams, read_events

REPO = Path(__file__).resolve().parents[1]
# random beams and the smooth estimate (one pass): 20 beams already move the error, which
# the thesis' pattern and reconstruction over its first beams do not (0.99)
LIGHT = ("beams=20", "strategy.kind=random", "reconstruction.method=smooth", "reconstruction.weighted=false",
         "sensor.spec=rlgd100")


def setup_of(*overrides):
    return build(load_mission_config(REPO / "configs" / "missions" / "pair.yaml", list(overrides)))


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.wall_clock
@pytest.mark.parametrize("over", ["tcp:127.0.0.1:0", "pty"])
async def test_a_device_mission_completes_and_agrees_with_the_fast_simulator(tmp_path, over):
    """As test_runtime's agreement test: mission time within 15 %, plume error within 0.05,
    at speedup 10 (the emulator sends a line every 10 ms of wall time, 10 in a dwell). At
    speedup 20, on 6 loaded workers, the runtime's wall time per beam made it 15.3 % slower."""
    sim = FastSim(setup_of(*LIGHT)).run()
    out = tmp_path / "run"
    run = await run_local(setup_of(*LIGHT, "runtime.sensor=device"), out, speedup=10, tdlas_over=over)
    assert run["beams"] == sim["beams"] == 20 and not run["interrupted"]
    assert abs(run["mission_time_s"] - sim["mission_time_s"]) <= 0.15 * sim["mission_time_s"]
    assert abs(run["plume_error"] - sim["plume_error"]) <= 0.05
    assert run["vehicles_lost"] == 0 and run["sensor_spec"] == "rlgd100"
    assert len(read_beams(out / "beams.csv")) == 20


@pytest.mark.wall_clock
async def test_a_device_sweeps_while_the_drone_flies_as_the_simulated_sensor_does(tmp_path):
    """strategy.sweep with runtime.sensor: device (TCP): while the rover stands, the sensor
    agent turns the lines the device sent during each sweep window into one reading at the
    window's middle; the emulator's gimbal tracks the flying drone. Against the same
    runtime mission with the simulated sensor (90 s of mission time, speedup 5): both
    complete, and the sweep readings and the plume error agree within 25 % and 0.1. At
    speedup 10, on 6 workers of the suite (AMD EPYC, 2 cores), the device's lines came late
    and the sensor agent read 12 sweep readings against the simulated sensor's 31."""
    sweeps = (*LIGHT, "strategy.sweep=true", "beams=100000", "max_mission_time_s=90")
    counts, errors = [], []
    for extra in ((), ("runtime.sensor=device",)):
        out = tmp_path / ("device" if extra else "simulated")
        kw = {"tdlas_over": "tcp:127.0.0.1:0"} if extra else {}
        run = await run_local(setup_of(*sweeps, *extra), out, speedup=5, **kw)
        assert not run["interrupted"] and run["vehicles_lost"] == 0
        counts.append(sum(r["pattern"] == "sweep" for r in read_beams(out / "beams.csv")))
        errors.append(run["plume_error"])
    simulated, device = counts
    assert simulated > 20 and abs(device - simulated) <= 0.25 * simulated, counts
    assert abs(errors[1] - errors[0]) <= 0.1, errors


@pytest.mark.wall_clock
@pytest.mark.parametrize("fault, after_s", [("stop", 1.5), ("saturated", None), ("silent", None),
                                            ("garbage", None), ("checksum", None)])
async def test_a_failed_device_takes_its_rover_out_and_its_tasks_go_to_the_other_pair(tmp_path, fault, after_s):
    """Two pairs; rover ugv1's TDLAS goes silent 1.5 s of wall time (75 s of mission
    time) after its first beam (``stop``), or from the start reads saturated, is silent,
    sends garbage or fails every checksum. Its sensor sends Status(unavailable), the
    allocator takes ugv1 out (its tasks reassigned) and the other pair completes the mission."""
    overrides = ("beams=40", "swarm.ugvs=2", "swarm.uavs=2", "runtime.sensor=device", "runtime.tdlas_timeout_s=0.5")
    setup = setup_of(*overrides)
    truth = load_truth(setup)
    port = free_port()
    # the emulators are a session of their own, as `swarm tdlas` is
    session = open_session(zenoh_config("peer", listen=[f"tcp/127.0.0.1:{port}"]))
    bus = Bus(session, asyncio.get_running_loop())
    keys = protocol.Keys(setup.cfg.name)
    stop = asyncio.Event()
    links, tasks = {}, []
    for i, (ugv, f) in enumerate((("ugv0", None), ("ugv1", fault))):
        ready = asyncio.get_running_loop().create_future()
        tasks.append(asyncio.create_task(run_emulator(sim_tdlas(setup, truth, i), ugv, "tcp:127.0.0.1:0", bus, keys,
                                                      50, stop, f, after_s or 1.0, on_ready=ready.set_result)))
        links[ugv] = await ready
    out = tmp_path / "run"
    try:
        summary = await run_local(setup, out, speedup=50, tdlas_links=links,
                                  conf=zenoh_config("peer", connect=[f"tcp/127.0.0.1:{port}"]))
    finally:
        stop.set()
        await asyncio.gather(*tasks)
        bus.close()
        session.close()
    assert summary["beams"] == 40 and not summary["interrupted"]
    assert summary["vehicles_lost"] == 1
    lost = read_events(out / "events.jsonl", "lost")
    assert [e["vehicle"] for e in lost] == ["ugv1"]
    why = {"stop": "silent"}.get(fault, fault)
    assert f"TDLAS {why}" in lost[0]["why"]
    assert read_events(out / "agents" / "tdlas_ugv1.events.jsonl", "device_failed")[0]["why"] == why
    rows = read_beams(out / "beams.csv")
    if fault == "stop":  # it measured before it fell silent; its queued tasks went to ugv0
        assert summary["tasks_reassigned"] >= 1
        assert {r["ugv_id"] for r in rows} == {"ugv0", "ugv1"}
        t_lost = lost[0]["time_s"]
        assert all(float(r["time_s"]) <= t_lost + 5 for r in rows if r["ugv_id"] == "ugv1")
    else:  # never one valid reading from ugv1
        assert {r["ugv_id"] for r in rows} == {"ugv0"}


def test_swarm_tdlas_refuses_bad_input_in_one_line():
    for args, words in ((["--link", "bluetooth:x"], "--link 'bluetooth:x': expected tcp:HOST:PORT"),
                        (["--link", "pty", "--spec", "laser"], "--spec 'laser': expected one of"),
                        (["--link", "pty", "--set", "scenario.plume=null"], "scenario.plume: null, but swarm tdlas"),
                        (["--link", "pty", "--ugv", "ugv7"], "--ugv ugv7: no rover of that id")):
        p = subprocess.run([sys.executable, "-m", "swarm.cli", "tdlas", *args], capture_output=True, text=True,
                           timeout=60)
        assert p.returncode == 2, p.stderr
        assert p.stderr.count("\n") == 1 and words in p.stderr, p.stderr


def test_the_field_config_uses_the_device_sensor_and_needs_no_plume():
    cfg = load_mission_config(REPO / "configs" / "deploy" / "field_pair.yaml")
    assert cfg.runtime.sensor == "device" and cfg.scenario.plume is None and not cfg.runtime.emulate
    assert cfg.runtime.tdlas_link.startswith("serial:")


@pytest.mark.wall_clock(nice=5)
async def test_the_simulated_sensor_agent_counts_invalid_readings_as_the_fast_simulator(tmp_path):
    """A plume of 6000 ppm saturates the rlgd100 (9999 ppm·m) on beams through its core: the
    runtime's simulated sensors read through SimTDLAS.read as the fast simulator does, and
    the allocator counts each cause."""
    overrides = ("beams=10", "strategy.kind=random", "sensor.spec=rlgd100", "scenario.peak_ppm=6000")
    sim = FastSim(setup_of(*overrides)).run()
    run = await run_local(setup_of(*overrides), tmp_path / "run", speedup=50)
    assert sim["readings_invalid"].get("saturated", 0) >= 1
    assert run["readings_invalid"] == sim["readings_invalid"]
    assert run["failed_beams"] == sim["failed_beams"] == sum(sim["readings_invalid"].values())
