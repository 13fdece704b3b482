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
