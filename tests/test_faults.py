"""Faults survived, in multi-process mode on real Zenoh (router + spawned clients):
agents killed (SIGKILL) or frozen (SIGSTOP), the allocator killed, no reading lost."""

import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from agents.journal import Journal, readings_published
from agents.launch import run_processes
from swarm import protocol
from swarm.build import build
from swarm.config import load_mission_config
from swarm.runlog import read_events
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


valid_logged = readings_published


def events(out, agent=None, event=None) -> list[dict]:
    """The run's events (the allocator's), or an agent's own."""
    return read_events(out / "events.jsonl" if agent is None else out / "agents" / f"{agent}.events.jsonl", event)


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
    # one run, two allocators: the second wrote on into the first's events
    assert [e["event"] for e in events(out) if e["event"] in ("started", "resumed")] == ["started", "resumed"]
    placed = {e["vehicle"]: e for e in events(out, event="placed")}  # planned from the drones' states
    assert "uav1" in placed and placed["uav1"]["battery_s"] is not None and len(placed["uav1"]["pos_m"]) == 3


def test_a_killed_drone_agent_loses_its_tasks_restarts_and_rejoins(tmp_path):
    out = tmp_path / "run"

    def on_start(procs):
        after_beams(out, 10, lambda: os.kill(procs[("uav", "uav1")].pid, signal.SIGKILL))

    # 200 beams: the restarted agent must rejoin before the end; an agent process needs 1.5 s
    # to start on a quiet machine, 12 s were seen under the suite's load, when 100 beams took 13.5 s
    summary = run_processes(setup_of("free_3x5", "name=killuav", "beams=200", "swarm.uavs=3"), out, speedup=50,
                            on_start=on_start)
    assert not summary["interrupted"] and summary["beams"] >= 50
    assert summary["vehicles_lost"] >= 1 and summary["restarts"] == {"uav uav1": 1}
    lost = [e for e in events(out, event="lost") if e["vehicle"] == "uav1"]
    assert lost and lost[0]["why"] == "uav agent uav1 gone from the bus"
    back = [e for e in events(out, event="back") if e["vehicle"] == "uav1"]
    assert back and back[0]["wall_s"] >= lost[0]["wall_s"]
    assert len(events(out, "uav1", "joined")) == 1  # the restarted agent, on the mission's clock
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
    lost = [e for e in events(out, event="lost") if e["vehicle"] == "ugv1"]
    assert lost, "the frozen rover was never taken out of the plan"
    detection_s = lost[0]["wall_s"] - frozen["at"]
    assert 0 < detection_s <= 2.0, detection_s
    # thawed, it found itself cut off from the allocator and held instead of flying on
    assert events(out, "ugv1", "allocator_gone")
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
    assert report["faults_not_detected"] == 0, json.dumps(report["fault_log"], indent=1)
    assert report["longest_detection_s"] is None or report["longest_detection_s"] <= 2.0
    assert report["longest_allocator_takeover_s"] is not None


async def test_a_drone_at_its_battery_reserve_goes_home_swaps_and_comes_back(tmp_path):
    from agents.launch import run_local

    out = tmp_path / "run"
    # the fast simulator needs 3 swaps for these 40 beams with 150 s of flight time
    summary = await run_local(setup_of("pair", "name=battery", "beams=40", "uav.flight_time_s=150",
                                       "uav.reserve_s=60", "uav.swap_s=30"), out, speedup=100)
    assert summary["beams"] == 40 and not summary["interrupted"]
    swaps = len(events(out, "uav0", "swapped"))
    assert swaps >= 2 and len(events(out, "uav0", "swap_home")) == swaps  # and it came back: all 40 beams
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
    ordered = sorted((e["vehicle"], e["task_id"]) for e in events(out, event="swap_ordered"))
    done = sorted((f"uav{j}", int(e["why"].split()[1])) for j in (0, 1)  # the drones flew each one home
                  for e in events(out, f"uav{j}", "swap_home") if e["why"].startswith("swap "))
    assert ordered and done == ordered
    own_and_ordered = sum(len(events(out, f"uav{j}", "swapped")) for j in (0, 1))
    assert summary["battery_swaps"] == own_and_ordered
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
    taker = {str(e["task_id"]): e["uav_id"] for e in events(out, event="taken_over")}
    assert taker
    measured_by = {}
    for path in (out / "measurements").glob("*.mlog"):
        j = Journal(path)
        for m in (protocol.decode(protocol.Measurement, r) for r in j.records):
            measured_by[str(m.task_id)] = m.uav_id
        j.close()
    assert {t: measured_by.get(t) for t in taker} == taker  # each with the drone that took it over
    assert summary["mission_time_s"] == pytest.approx(fast["mission_time_s"], rel=0.15)


async def test_a_restarted_allocator_that_finds_an_agent_gone_places_the_others_and_goes_on(tmp_path):
    """An allocator that resumes a mission while an agent is away (under load, one that is
    itself restarting): the missing drone is lost at the takeover, which already dispatches
    the others' first tasks, and the vehicles that answer are still placed where they are."""
    import asyncio
    import multiprocessing

    from agents.launch import _agent_process, agent_list, free_port, make_agent, run_agent
    from swarm.build import load_truth
    from swarm.bus import Bus, open_session, zenoh_config
    from swarm.config import dump
    from swarm.runlog import RunFolder

    setup = setup_of("pairs2", *THESIS, "name=resume_missing", "beams=30")
    cfg, out = setup.cfg, tmp_path / "run"
    RunFolder.prepare(out, dump(cfg))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    # Zenoh's default lease in this process: its sessions share the GIL with the planner
    router = open_session(zenoh_config("router", listen=[endpoint]))
    session = open_session(zenoh_config("client", connect=[endpoint]))
    bus, keys, truth = Bus(session, asyncio.get_running_loop()), protocol.Keys(cfg.name), load_truth(setup)
    # every agent but the allocator here, each with its own stop; the first allocator is a
    # process of its own, to be killed as a crash would (a stopped one would stop the mission)
    others = [(role, aid) for role, aid in agent_list(setup) if role != "allocator"]
    stops = {aid: asyncio.Event() for _, aid in others}
    runs = {aid: asyncio.create_task(make_agent(role, aid, setup, bus, keys, out / "agents",
                                                truth=truth if role == "sensor" else None).run(stops[aid]))
            for role, aid in others}
    first = multiprocessing.get_context("spawn").Process(
        target=_agent_process, args=("allocator", "allocator", cfg.model_dump(mode="json"), endpoint, str(out), 50,
                                     False, None, os.getpid()))
    first.start()
    try:
        deadline = time.monotonic() + 90
        while len(rows_of(out)) < 10 and time.monotonic() < deadline and first.is_alive():
            await asyncio.sleep(0.05)
        assert len(rows_of(out)) >= 10
        os.kill(first.pid, signal.SIGKILL)
        first.join()
        stops["uav1"].set()  # uav1's agent ends: its token leaves the bus with it
        await asyncio.wait_for(runs.pop("uav1"), 10)
        code = await asyncio.wait_for(run_agent("allocator", "allocator", cfg, zenoh_config(
            "client", connect=[endpoint]), out, speedup=50, own_folder=False, resume=True), 120)
        assert code == 0
        await asyncio.wait_for(asyncio.gather(*runs.values()), 10)  # the mission's stop ended them
    finally:
        if first.is_alive():
            first.kill()
        for aid in stops:
            stops[aid].set()
        await asyncio.gather(*runs.values(), return_exceptions=True)
        bus.close()
        session.close()
        router.close()
    summary = json.loads((out / "summary.json").read_text())
    assert not summary["interrupted"] and summary["beams"] == 30
    assert summary["vehicles_lost"] == 1 and summary["readings_replayed"] >= 10
    assert summary["beams"] == summary["readings"] == valid_logged(out)
    rows = rows_of(out)
    assert len(rows) == 30 and {r["uav_id"] for r in rows[-10:]} == {"uav0"}  # uav1 gone, uav0 flies on
    lost = events(out, event="lost")
    assert [(e["vehicle"], e["why"]) for e in lost] == [("uav1", "uav agent uav1 not on the bus at the takeover")]
    placed = [e["vehicle"] for e in events(out, event="placed")]
    assert "ugv0" in placed and "uav1" not in placed


def _children(pid: int) -> list[int]:
    """The live processes whose parent is ``pid`` (Linux /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):  # ended while read
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(stat.parent.name))
    return out


def _running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads processes from /proc")
@pytest.mark.xdist_group("agent-processes")  # one burst of agent start-ups at a time
def test_agent_processes_end_when_their_launcher_is_killed(tmp_path):
    """A launcher killed outright (a test's timeout, the OOM killer) takes its agent
    processes with it: none lives on as an orphan, and the allocator completes the run
    folder as after Ctrl-C."""
    import subprocess
    import sys

    out = tmp_path / "run"
    launcher = subprocess.Popen([sys.executable, "-m", "swarm.cli", "run", REPO / "configs/missions/pair.yaml",
                                 "--processes", "--out", out, "--set", "name=orphans", "--set", "beams=1000"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 90
        while len(rows_of(out)) < 2 and time.monotonic() < deadline and launcher.poll() is None:
            time.sleep(0.05)
        assert len(rows_of(out)) >= 2, "the mission did not get going"
        agents = _children(launcher.pid)
        assert len(agents) >= 4  # allocator, rover, drone, sensor (and multiprocessing's helpers)
    finally:
        launcher.kill()
        launcher.wait()
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and any(map(_running, agents)):
        time.sleep(0.05)
    left = [pid for pid in agents if _running(pid)]
    for pid in left:  # do not leave them to load the machine
        os.kill(pid, signal.SIGKILL)
    assert left == []
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and summary["beams"] >= 2
