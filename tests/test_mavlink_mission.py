"""A 20-beam mission whose vehicles are MAVLink autopilots (PX4 emulators) over real UDP."""

import csv
from pathlib import Path

from agents.launch import run_local
from swarm.build import build
from swarm.config import load_sim_config

REPO = Path(__file__).resolve().parents[1]


async def test_a_20_beam_mission_completes_over_udp_mavlink(tmp_path):
    setup = build(load_sim_config(REPO / "configs/missions/mavlink_pair.yaml"))
    out = tmp_path / "run"
    summary = await run_local(setup, out, speedup=10)
    assert summary["beams"] == 20 and not summary["interrupted"] and summary["failed_beams"] == 0
    rows = list(csv.DictReader(open(out / "beams.csv")))
    assert len(rows) == 20
    # the drone flew at its goals' height (top layer, 9.5 m) within the 1 m arrival tolerance
    assert all(abs(float(r["uav_z"]) - 9.5) <= 1.0 for r in rows)
    assert summary["ugv_distance_m"] > 10 and summary["uav_distance_m"] > 10


async def test_a_drone_whose_heartbeat_stops_is_unavailable_and_its_tasks_are_reassigned(tmp_path):
    import asyncio

    from agents.launch import start_emulators

    setup = build(load_sim_config(REPO / "configs/missions/mavlink_pair.yaml", [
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
    rows = list(csv.DictReader(open(out / "beams.csv")))
    # a few beams of uav1 may have been in flight when it went silent; then only uav0 measures
    late = rows[-6:]
    assert all(r["uav_id"] == "uav0" for r in late)
    log = (out / "agents" / "uav1.log").read_text()
    assert "autopilot link lost" in log
    assert "uav1 lost" in (out / "agents" / "allocator.log").read_text()
