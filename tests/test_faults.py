"""Faults survived, in multi-process mode on real Zenoh (router + spawned clients):
agents killed (SIGKILL) or frozen (SIGSTOP), the allocator killed, no reading lost."""

import os
import re
import signal
import threading
import time
from datetime import datetime
from pathlib import Path

import pytest

from agents.journal import Journal
from agents.launch import run_processes
from swarm import protocol
from swarm.build import build
from swarm.config import load_mission_config
from tests.conftest import THESIS
from swarm.runlog import read_beams

REPO = Path(__file__).resolve().parents[1]


def setup_of(name, *overrides):
    return build(load_mission_config(REPO / "configs" / "missions" / f"{name}.yaml", list(overrides)))


def rows_of(out):
    path = out / "beams.csv"
    return read_beams(path) if path.exists() else []


def after_beams(out, n, action, timeout_s=90):
    """Run ``action()`` in a thread once beams.csv has ``n`` rows."""
    def watch():
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and len(rows_of(out)) < n:
            time.sleep(0.05)
        action()
    t = threading.Thread(target=watch, daemon=True)
    t.start()
    return t


def valid_logged(out) -> int:
    """Valid readings in every sensor's durable log."""
    n = 0
    for path in sorted((out / "measurements").glob("*.mlog")):
        j = Journal(path)
        n += sum(protocol.decode(protocol.Measurement, r).valid for r in j.records)
        j.close()
    return n


def log_time(line: str) -> float:
    return datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()


def test_a_killed_allocator_restarts_rebuilds_from_the_sensor_logs_and_loses_nothing(tmp_path):
    out = tmp_path / "run"
    killed = {}

    def on_start(procs):
        def kill():
            killed["rows"] = len(rows_of(out))
            os.kill(procs[("allocator", "allocator")].pid, signal.SIGKILL)
        after_beams(out, 20, kill)

    summary = run_processes(setup_of("pairs2", *THESIS, "name=killalloc", "beams=60"), out, speedup=50, on_start=on_start)
    assert killed["rows"] >= 20 and summary["restarts"] == {"allocator allocator": 1}
    assert not summary["interrupted"] and summary["beams"] >= 60
    assert summary["readings_replayed"] >= 20
    # every reading any sensor published is in the final estimate, once
    assert summary["beams"] == summary["readings"] == valid_logged(out)
    rows = rows_of(out)
    assert len(rows) == summary["beams"]
    assert len({(r["ugv_id"], r["uav_id"], r["time_s"]) for r in rows}) == len(rows)
    log = (out / "agents" / "allocator.log").read_text()
    assert "resumed the mission in progress" in log
    assert re.search(r"uav1 at \(.*\) m, \d+ s of battery", log)  # planned from the drones' states


def test_a_killed_drone_agent_loses_its_tasks_restarts_and_rejoins(tmp_path):
    out = tmp_path / "run"

    def on_start(procs):
        after_beams(out, 10, lambda: os.kill(procs[("uav", "uav1")].pid, signal.SIGKILL))

    summary = run_processes(setup_of("free_3x5", "name=killuav", "beams=50", "swarm.uavs=3"), out, speedup=50,
                            on_start=on_start)
    assert not summary["interrupted"] and summary["beams"] >= 50
    assert summary["vehicles_lost"] >= 1 and summary["restarts"] == {"uav uav1": 1}
    log = (out / "agents" / "allocator.log").read_text()
    assert re.search(r"uav1 lost .*uav agent uav1 gone from the bus", log)
    assert "uav1 back" in log
    assert "joined the mission in progress" in (out / "agents" / "uav1.log").read_text()
    assert summary["beams"] == summary["readings"] == valid_logged(out)


@pytest.mark.wall_clock(nice=5)
@pytest.mark.xdist_group("agent-processes")  # one burst of agent start-ups at a time
def test_a_frozen_rover_agent_is_detected_within_two_seconds_and_its_tasks_reassigned(tmp_path):
    out = tmp_path / "run"
    frozen = {}

    def on_start(procs):
        def freeze():
            pid = procs[("ugv", "ugv1")].pid
            frozen["at"] = time.time()
            os.kill(pid, signal.SIGSTOP)
            time.sleep(4.0)
            os.kill(pid, signal.SIGCONT)
        after_beams(out, 10, freeze)

    summary = run_processes(setup_of("pairs2", *THESIS, "name=freeze", "beams=60"), out, speedup=50, on_start=on_start)
    assert not summary["interrupted"] and summary["beams"] >= 60
    lost = [line for line in (out / "agents" / "allocator.log").read_text().splitlines() if "ugv1 lost" in line]
    assert lost, "the frozen rover was never taken out of the plan"
    detection_s = log_time(lost[0]) - frozen["at"]
    assert 0 < detection_s <= 2.0, detection_s
    # thawed, it found itself cut off from the allocator and held instead of flying on
    assert "allocator gone from the bus" in (out / "agents" / "ugv1.log").read_text()
    assert summary["beams"] == summary["readings"] == valid_logged(out)


@pytest.mark.wall_clock(nice=5)
@pytest.mark.xdist_group("agent-processes")  # one burst of agent start-ups at a time
def test_a_short_soak_loses_no_reading_and_detects_every_fault(tmp_path):
    """bench/soak.py at a small scale: 3 pairs, 12 simulated minutes at x40, a fault every 2
    minutes, the allocator killed once (the full run's figures are in docs/reliability.md)."""
    import sys

    sys.path.insert(0, str(REPO / "bench"))
    from soak import soak

    report = soak(pairs=3, minutes=12, speedup=40, every_min=2, allocator_kills=1, out=tmp_path / "soak")
    assert report["mission_finished"] and report["faults"] == 5 and report["allocator_kills"] == 1
    assert report["readings_published"] == report["beams_in_estimate"] == report["rows_in_beams_csv"] > 0
    assert report["faults_not_detected"] == 0
    assert report["longest_detection_s"] is None or report["longest_detection_s"] <= 2.0
    assert report["longest_allocator_takeover_s"] is not None


async def test_a_drone_at_its_battery_reserve_goes_home_swaps_and_comes_back(tmp_path):
    from agents.launch import run_local

    out = tmp_path / "run"
    # the fast simulator needs 3 swaps for these 40 beams with 150 s of flight time
    summary = await run_local(setup_of("pair", "name=battery", "beams=40", "uav.flight_time_s=150",
                                       "uav.reserve_s=60", "uav.swap_s=30"), out, speedup=100)
    assert summary["beams"] == 40 and not summary["interrupted"]
    log = (out / "agents" / "uav0.log").read_text()
    swaps = log.count("battery swapped")
    assert swaps >= 2 and log.count("home for a swap") == swaps  # and it came back: all 40 beams
    assert summary["battery_swaps"] == swaps  # the drone's own swaps, reported to the allocator


@pytest.mark.wall_clock
async def test_a_free_swarm_sends_an_idle_drone_low_on_battery_for_a_swap(tmp_path):
    from agents.launch import run_local
    from sim.fastsim import FastSim

    args = ("name=battery", "beams=60", "swarm.mode=free", "swarm.ugvs=1", "swarm.uavs=2",
            "uav.flight_time_s=300", "uav.reserve_s=60", "uav.swap_s=30")
    fast = FastSim(setup_of("pair", *args)).run()
    out = tmp_path / "run"
    summary = await run_local(setup_of("pair", *args), out, speedup=20)
    assert summary["beams"] == 60 and not summary["interrupted"]
    ordered = (out / "agents" / "allocator.log").read_text().count("home for a battery swap")
    done = sum((out / "agents" / f"uav{j}.log").read_text().count("home for a swap (swap") for j in (0, 1))
    assert ordered >= 1 and done == ordered
    logs = [(out / "agents" / f"uav{j}.log").read_text() for j in (0, 1)]
    assert summary["battery_swaps"] == sum(log.count("battery swapped") for log in logs)  # ordered and own
    # the runtime and the fast simulator drive the same core: same mission time within 15 %
    assert summary["mission_time_s"] == pytest.approx(fast["mission_time_s"], rel=0.15)


@pytest.mark.wall_clock
async def test_a_drone_takes_over_a_task_in_the_runtime_and_its_sensor_measures_it(tmp_path):
    from agents.launch import run_local
    from sim.fastsim import FastSim

    # best beams: the drones are the bottleneck, so idle drones take over waiting rovers' tasks
    args = ("name=takeover", "beams=60", "swarm.mode=free", "swarm.ugvs=2", "swarm.uavs=2",
            "strategy.kind=best_beam", "cost.c=30")
    fast = FastSim(setup_of("pair", *args)).run()
    out = tmp_path / "run"
    # beams of 2-3 s, and a drone's every wall millisecond of messaging and planning counts
    # times the speedup on its clock: hence a low one
    summary = await run_local(setup_of("pair", *args), out, speedup=5)
    assert summary["beams"] == 60 and not summary["interrupted"]
    taker = dict(re.findall(r"task (\d+) taken over by (\w+)", (out / "agents" / "allocator.log").read_text()))
    assert taker
    measured_by = {}
    for path in (out / "measurements").glob("*.mlog"):
        j = Journal(path)
        for m in (protocol.decode(protocol.Measurement, r) for r in j.records):
            measured_by[str(m.task_id)] = m.uav_id
        j.close()
    assert {t: measured_by.get(t) for t in taker} == taker  # each with the drone that took it over
    assert summary["mission_time_s"] == pytest.approx(fast["mission_time_s"], rel=0.15)
