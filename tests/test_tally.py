"""One run tally (swarm/tally.py) for the fast simulator and the runtime."""

import asyncio
from pathlib import Path

import zenoh

from agents.launch import free_port, run_local
from sim.fastsim import FastSim
from swarm import protocol
from swarm.build import build
from swarm.bus import zenoh_config
from swarm.config import load_mission_config
from swarm.runlog import read_beams

REPO = Path(__file__).resolve().parents[1]


def _setup(*overrides):
    return build(load_mission_config(REPO / "configs" / "missions" / "pair.yaml", list(overrides)))


async def test_the_runtime_counts_the_odometers_vehicles_report_at_arrival(tmp_path):
    """Every row's distances are the odometers its vehicles reported on arriving for it; the
    summary's are the last ones reported. The summary has the fast simulator's keys, in the
    same order, and adds only the runtime's own."""
    port = free_port()
    listener = zenoh.open(zenoh_config("peer", listen=[f"tcp/127.0.0.1:{port}"]))
    arrivals: list[protocol.Status] = []
    sub = listener.declare_subscriber(
        "swarm/pair/*/*/status", lambda s: arrivals.append(protocol.decode(protocol.Status, s.payload.to_bytes())))
    try:
        out = tmp_path / "run"
        summary = await run_local(_setup("beams=12"), out, speedup=50,
                                  conf=zenoh_config("peer", connect=[f"tcp/127.0.0.1:{port}"]))
        await asyncio.sleep(0.2)
    finally:
        sub.undeclare()
        listener.close()
    rows = read_beams(out / "beams.csv")
    assert summary["beams"] == len(rows) == 12
    reports = {vid: [s for s in arrivals if s.id == vid and s.event == "arrived"] for vid in ("ugv0", "uav0")}
    assert all(reports.values())
    for r in rows:
        for kind in ("ugv", "uav"):
            before = [s for s in reports[r[f"{kind}_id"]] if s.time_s <= float(r["time_s"])]
            assert float(r[f"{kind}_distance_m"]) == round(before[-1].distance_m, 3)
    for kind in ("ugv", "uav"):
        reported = {s.distance_m for s in arrivals if s.id == f"{kind}0"}
        assert summary[f"{kind}_distance_m"] in reported
        assert round(summary[f"{kind}_distance_m"], 3) >= float(rows[-1][f"{kind}_distance_m"]) > 0

    sim = FastSim(_setup("beams=12")).run()
    assert list(sim) == [k for k in summary if k in sim]
    assert set(summary) - set(sim) == {"runtime", "speedup", "messages_rejected", "vehicles_lost",
                                       "tasks_reassigned", "readings", "readings_replayed"}
