"""A 20-beam mission whose vehicles are MAVLink autopilots (PX4 emulators) over real UDP."""

from pathlib import Path

import pytest

from agents.launch import run_local
from swarm.build import build
from swarm.config import load_mission_config
from swarm.runlog import read_beams, read_events

# autopilot instances 0-39 (MAVLink UDP 14540-14619): one worker runs the tests in this block
# of instances, one at a time (tests/conftest.py); they wait for autopilot timers and rates
pytestmark = [pytest.mark.xdist_group("mavlink-0-39"), pytest.mark.wall_clock(nice=5)]

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.wall_clock  # its mission time against the kinematic fast simulation's
async def test_a_20_beam_mission_completes_over_udp_mavlink(tmp_path):
    setup = build(load_mission_config(REPO / "configs/missions/mavlink_pair.yaml"))
    out = tmp_path / "run"
    import asyncio

    summary = await asyncio.wait_for(run_local(setup, out, speedup=10), 120)  # a stall fails, not hangs
    assert summary["beams"] == 20 and not summary["interrupted"] and summary["failed_beams"] == 0
    rows = read_beams(out / "beams.csv")
    assert len(rows) == 20
    # the drone flew at its goals' height (top layer, 9.5 m) within the 1 m arrival tolerance
    assert all(abs(float(r["uav_z"]) - 9.5) <= 1.0 for r in rows)
    assert summary["ugv_distance_m"] > 10 and summary["uav_distance_m"] > 10
    # the emulator moves with sim.kinematics: the mission takes about as long as the same
    # beams in the kinematic fast simulation (measured: 137-147 s, median 138, against 121 s at speedup
    # 10; the rest is autopilot handshakes and message hops stretched by the speedup)
    from sim.fastsim import FastSim

    kinematic = FastSim(build(load_mission_config(REPO / "configs/missions/mavlink_pair.yaml",
                                              ["runtime.driver=simulated"]))).run()
    assert abs(summary["mission_time_s"] / kinematic["mission_time_s"] - 1) <= 0.3


async def test_a_mission_longer_than_a_battery_completes_with_the_drone_flying_again_after_each_swap(tmp_path):
    import asyncio
    import json

    # a 60 s battery for a mission of some 200 s of flight: PX4 emulator's ground crew swaps
    # a landed drone's battery in 10 s; the drone takes off again from its pad each time
    flight_s, speed_mps = 60.0, 2.0
    setup = build(load_mission_config(REPO / "configs/missions/mavlink_pair.yaml", [
        "name=mavlink_swaps", f"uav.flight_time_s={flight_s}", "uav.reserve_s=15", "uav.swap_s=10",
        f"uav.speed_mps={speed_mps}"]))
    out = tmp_path / "run"
    await asyncio.wait_for(run_local(setup, out, speedup=10), 120)  # a stall fails, not hangs
    saved = json.loads((out / "summary.json").read_text())
    assert saved["beams"] == 20 and not saved["interrupted"] and saved["failed_beams"] == 0
    assert saved["battery_swaps"] >= len(setup.uavs) == 1  # every drone swapped
    rows = read_beams(out / "beams.csv")
    assert len(rows) == 20
    assert all(abs(float(r["uav_z"]) - 9.5) <= 1.0 for r in rows)
    # the battery drains only in the air, and the drone moves at most speed_mps: the distance
    # it flew is more than one battery could carry, so it flew on after a swap
    assert float(rows[-1]["uav_distance_m"]) / speed_mps > 1.2 * flight_s


async def test_a_drone_whose_heartbeat_stops_is_unavailable_and_its_tasks_are_reassigned(tmp_path):
    import asyncio

    from agents.launch import start_emulators

    setup = build(load_mission_config(REPO / "configs/missions/mavlink_pair.yaml", [
        "name=mavlink_loss", "beams=14", "swarm.ugvs=2", "swarm.uavs=2", "strategy.kind=random",
        "runtime.emulate=false", "runtime.link_timeout_s=1.5"]))
    emulators = await start_emulators(setup, 10)
    uav1 = emulators[1]
    assert uav1.instance == 1
    silenced = {}

    def on_progress(beam, total, err, t):
        if beam == 4 and not silenced:
            silenced["beam"] = beam
            asyncio.get_running_loop().create_task(uav1.stop())  # the autopilot goes silent

    out = tmp_path / "run"
    try:
        summary = await asyncio.wait_for(run_local(setup, out, speedup=10, on_progress=on_progress), 120)
    finally:
        for emu in emulators:
            await emu.stop()
    assert summary["beams"] == 14 and not summary["interrupted"]
    assert summary["vehicles_lost"] == 1 and summary["tasks_reassigned"] >= 1
    rows = read_beams(out / "beams.csv")
    # a few beams of uav1 may have been in flight when it went silent; then only uav0 measures
    late = rows[-6:]
    assert all(r["uav_id"] == "uav0" for r in late)
    assert len(read_events(out / "agents" / "uav1.events.jsonl", "link_lost")) == 1
    lost = read_events(out / "events.jsonl", "lost")  # taken out for the reason its agent gave
    assert [(e["vehicle"], e["why"]) for e in lost] == [("uav1", "autopilot link lost")]


async def test_an_offboard_switch_refused_every_time_is_reported_as_a_failed_task(tmp_path):
    import asyncio
    import time

    from agents.launch import make_agent
    from sim.autopilot import Px4Emulator
    from swarm import protocol
    from swarm.bus import Bus, open_session, zenoh_config

    setup = build(load_mission_config(REPO / "configs/missions/mavlink_pair.yaml", [
        "name=mode_refused", "runtime.emulate=false"]))
    emu = await Px4Emulator(0, "quad", speedup=10, reject_offboard=1000).start()
    session = open_session(zenoh_config("peer"))
    bus = Bus(session, asyncio.get_running_loop())
    keys = protocol.Keys("mode_refused")
    statuses = bus.subscribe(keys.status("uav"))
    agent = make_agent("uav", "uav0", setup, bus, keys, tmp_path)
    stop = asyncio.Event()
    run = asyncio.create_task(agent.run(stop))
    try:
        await asyncio.sleep(1.0)  # the agent connects to its autopilot
        bus.put(keys.control(), protocol.encode(protocol.Control("start", time.time(), 10.0, 0.0)))
        x, y, _ = setup.uavs["uav0"]
        bus.put(keys.goal("uav", "uav0"), protocol.encode(protocol.Goal(7, (x, y, 5.5), None, 0.0)))
        t0 = time.monotonic()
        failed = None
        while failed is None and time.monotonic() - t0 < 30:
            for _, payload, _ in await asyncio.wait_for(statuses.batch(), 30):
                msg = protocol.decode(protocol.Status, payload)
                if msg.event == "failed":
                    failed = msg
        assert failed is not None and failed.task_id == 7
        assert "mode switch to offboard refused 5 times" in failed.reason
        assert time.monotonic() - t0 >= 0.2 + 0.4 + 0.8 + 1.6  # retried with backoff
        assert [r for c, r in emu.commands if c == 176] == [1] * 5  # TEMPORARILY_REJECTED
        assert not run.done()  # the agent goes on
    finally:
        stop.set()
        await asyncio.wait_for(run, 10)
        bus.undeclare(statuses.subscriber)
        bus.close()
        session.close()
        await emu.stop()


def test_a_silent_autopilot_at_start_is_a_one_line_error_from_swarm_agent(tmp_path):
    import subprocess
    import sys
    import time

    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "swarm.cli", "agent", "uav", "--id", "uav0",
                        str(REPO / "configs/missions/mavlink_pair.yaml"), "--out", str(tmp_path),
                        "--mavlink", "udp:127.0.0.1:14539"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    # the agent's log goes to stderr too; the error itself is the last line, once
    assert r.stderr.strip().splitlines()[-1] == ("swarm: error: uav uav0: connect: no autopilot HEARTBEAT "
                                                 "on udp 127.0.0.1:14539 within 5 s")
    assert "Traceback" not in r.stderr
    assert time.monotonic() - t0 < 15


def test_multi_process_mode_starts_an_emulator_process_per_vehicle(tmp_path):
    import multiprocessing

    from agents.launch import run_processes

    setup = build(load_mission_config(REPO / "configs/missions/mavlink_pair.yaml", ["name=mavlink_procs", "beams=6"]))
    summary = run_processes(setup, tmp_path / "run", speedup=10)
    assert summary["beams"] == 6 and not summary["interrupted"]
    assert {p.name for p in multiprocessing.active_children()} == set()  # emulators and agents gone
    assert "mission started" in (tmp_path / "run" / "agents" / "uav0.log").read_text()
