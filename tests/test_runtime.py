"""The distributed runtime on real Zenoh sessions over loopback (no mocks)."""

import asyncio
import json
import multiprocessing
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from agents.launch import make_agent, run_local, run_processes
from sim.fastsim import FastSim
from swarm import protocol
from swarm.build import build
from swarm.bus import Bus, open_session, zenoh_config
from swarm.config import load_mission_config
from tests.conftest import interrupt_when
from swarm.runlog import read_beams

REPO = Path(__file__).resolve().parents[1]


def setup_of(name, *overrides):
    return build(load_mission_config(REPO / "configs" / "missions" / f"{name}.yaml", list(overrides)))


def rows_of(out):
    return read_beams(out / "beams.csv")


async def test_two_pairs_complete_a_100_beam_mission_and_both_measure(tmp_path):
    out = tmp_path / "run"
    summary = await run_local(setup_of("pairs2", "beams=100", "max_mission_time_s=null"), out, speedup=100)
    # sweep readings still in flight when the 100th arrives are kept too: no reading is lost
    assert summary["beams"] >= 100 and not summary["interrupted"]
    rows = rows_of(out)
    assert len(rows) == summary["beams"]
    assert Counter(r["ugv_id"] for r in rows).keys() == {"ugv0", "ugv1"}
    assert {(r["ugv_id"], r["uav_id"]) for r in rows} <= {("ugv0", "uav0"), ("ugv1", "uav1")}
    assert json.loads((out / "summary.json").read_text())["beams"] == summary["beams"]
    files = {p.name for p in (out / "agents").iterdir()}
    assert {f for f in files if f.endswith(".log")} == {
        "allocator.log", "ugv0.log", "ugv1.log", "uav0.log", "uav1.log", "tdlas_ugv0.log", "tdlas_ugv1.log"}
    # a vehicle still up when the allocator leaves at the end records that it is gone
    assert {f for f in files if not f.endswith(".log")} <= {
        f"{v}.events.jsonl" for v in ("ugv0", "ugv1", "uav0", "uav1")}


async def test_free_swarm_of_3_rovers_and_5_drones_uses_every_vehicle(tmp_path):
    out = tmp_path / "run"
    summary = await run_local(setup_of("free_3x5", "beams=150"), out, speedup=100)
    assert summary["beams"] == 150
    rows = rows_of(out)
    assert {r["ugv_id"] for r in rows} == {"ugv0", "ugv1", "ugv2"}
    assert {r["uav_id"] for r in rows} == {f"uav{i}" for i in range(5)}


def test_multi_process_mode_completes(tmp_path):
    out = tmp_path / "run"
    summary = run_processes(setup_of("pair", "beams=15"), out, speedup=100)
    assert summary["beams"] == 15 and len(rows_of(out)) == 15
    assert len([p for p in (out / "agents").iterdir() if p.suffix == ".log"]) == 4
    assert multiprocessing.active_children() == []


@pytest.mark.wall_clock
async def test_runtime_and_fast_sim_agree(tmp_path):
    """configs/missions/pair.yaml: same seed, 200 beams: mission time within 15 %, error within 0.05.

    At `swarm run`'s default speedup (20): the runtime's few milliseconds of messaging and
    computation per beam count on the mission clock times the speedup (docs/benchmarks.md)."""
    setup = setup_of("pair")
    sim = FastSim(setup).run()
    out = tmp_path / "run"
    run = await run_local(setup_of("pair"), out, speedup=20)
    assert run["beams"] == sim["beams"] == 200
    assert abs(run["mission_time_s"] - sim["mission_time_s"]) <= 0.15 * sim["mission_time_s"]
    assert abs(run["plume_error"] - sim["plume_error"]) <= 0.05


@pytest.mark.wall_clock(nice=0)
async def test_runtime_and_fast_sim_agree_with_the_information_planner(tmp_path):
    """pair.yaml with the default method (smooth + info), 30 beams: mission time within
    15 %, error within 0.05. At speedup 4: the planner's tens of milliseconds per decision
    count on the mission clock times the speedup (docs/benchmarks.md)."""
    info = ("strategy.kind=info", "reconstruction.method=smooth", "beams=30")
    sim = FastSim(setup_of("pair", *info)).run()
    run = await run_local(setup_of("pair", *info), tmp_path / "run", speedup=4)
    assert run["beams"] == sim["beams"] == 30
    assert abs(run["mission_time_s"] - sim["mission_time_s"]) <= 0.15 * sim["mission_time_s"]
    assert abs(run["plume_error"] - sim["plume_error"]) <= 0.05


@pytest.mark.wall_clock(nice=0)
async def test_runtime_and_fast_sim_agree_on_sweeps(tmp_path):
    """pair.yaml with the default method and sweeps, 60 s of mission time at speedup 3: the
    sensor agent's sweep readings (drone states interpolated at its reading times) come at
    the fast simulator's rate per metre of drone flight, within 20 %, and every one is in
    the estimate. Readings per metre, not per run: the runtime's planner answers after its
    wall time times the speedup, so its drones fly less in 60 s (55 m against 90 m on a
    quiet machine), and from the first decision taken at another moment the two missions
    fly different paths; their errors at 60 s (one found the plume, the other not yet)
    are chance, not agreement. Counted up to each mission's last task reading, per metre of
    the legs the drone flew while its rover stood (straight from one task's drone pose to
    the next; a rover that moves reads nothing): the drone's odometer counted every leg,
    so the share of legs with a moving rover, which differs between the two plans, moved
    the figure; and on the last task's row the runtime's odometer can lag one leg (once
    70 m against 82 m of standing legs alone, the runtime then 23 % high). At load 6 it
    also came out 28 % low: the sensor agent, behind the drone's states, stopped at the
    task's own reading and dropped the windows it had not yet read."""
    info = ("strategy.kind=info", "reconstruction.method=smooth", "reconstruction.traversal=exact",
            "strategy.sweep=true", "beams=100000", "max_mission_time_s=60")
    sim_rows = []
    FastSim(setup_of("pair", *info), on_beam=sim_rows.append).run()
    run = await run_local(setup_of("pair", *info), tmp_path / "run", speedup=3)
    run_rows = rows_of(tmp_path / "run")

    def per_metre(rows):
        tasks = sorted((r for r in rows if r["pattern"] != "sweep"), key=lambda r: float(r["time_s"]))
        sweeps = sum(r["pattern"] == "sweep" and float(r["time_s"]) <= float(tasks[-1]["time_s"]) for r in rows)
        pose = lambda r, keys: np.array([float(r[k]) for k in keys])  # noqa: E731
        standing = sum(np.linalg.norm(pose(b, ("uav_x", "uav_y", "uav_z")) - pose(a, ("uav_x", "uav_y", "uav_z")))
                       for a, b in zip(tasks, tasks[1:])
                       if np.linalg.norm(pose(b, ("ugv_x", "ugv_y")) - pose(a, ("ugv_x", "ugv_y"))) < 0.3)
        return sweeps, sweeps / standing

    (n_sim, per_m_sim), (n_run, per_m_run) = per_metre(sim_rows), per_metre(run_rows)
    assert n_sim > 100 and n_run > 50
    assert abs(per_m_run - per_m_sim) <= 0.2 * per_m_sim, (per_m_run, per_m_sim)
    assert run["readings"] == run["beams"] == len(run_rows)


@pytest.mark.wall_clock(nice=5)
def test_clean_shutdown_leaves_no_threads(tmp_path):
    """As swarm run does it: asyncio.run; afterwards no Zenoh, executor or agent thread."""
    before = {t.ident for t in threading.enumerate()}
    asyncio.run(run_local(setup_of("pair", "beams=5"), tmp_path / "run", speedup=100))
    time.sleep(0.3)
    left = [t.name for t in threading.enumerate() if t.ident not in before]
    assert left == []
    assert multiprocessing.active_children() == []


async def test_malformed_messages_are_dropped_and_counted(tmp_path):
    """A rogue session floods measurement and goal keys with junk; the mission completes."""
    setup = setup_of("pair", "beams=20")
    stop = threading.Event()

    # the rogue is a separate session that connects to the mission's session
    port = _free_port()
    conf = zenoh_config("peer", listen=[f"tcp/127.0.0.1:{port}"])

    def rogue_connected():
        s = zenoh.open(zenoh_config("peer", connect=[f"tcp/127.0.0.1:{port}"]))
        try:
            while not stop.is_set():
                s.put("swarm/pair/measurement/rogue/1", b"\xc1garbage")
                s.put("swarm/pair/ugv/ugv0/goal", msgpack.packb([99, "Goal"]))
                s.put("swarm/pair/measurement/rogue/2", msgpack.packb([protocol.SCHEMA_VERSION, "Measurement",
                                                                       "rogue", 2, float("nan")]))
                time.sleep(0.01)
        finally:
            s.close()

    th = threading.Thread(target=rogue_connected)
    task = asyncio.create_task(run_local(setup, tmp_path / "run", speedup=100, conf=conf))
    await asyncio.sleep(0.3)
    th.start()
    try:
        summary = await task
    finally:
        stop.set()
        th.join()
    assert summary["beams"] == 20 and not summary["interrupted"]
    assert summary["messages_rejected"] > 0
    log = (tmp_path / "run" / "agents" / "allocator.log").read_text()
    assert log.count("dropped a malformed Measurement") == 1  # logged once per sender
    assert "dropped a malformed Goal" in (tmp_path / "run" / "agents" / "ugv0.log").read_text()


def _free_port():
    from agents.launch import free_port
    return free_port()


async def test_the_estimate_is_broadcast_at_most_every_period_and_at_the_end(tmp_path):
    """With a period longer than the mission: the first beam's estimate and the final one,
    nothing between (0 sends one after every beam: bench/wire.py measured both)."""
    setup = setup_of("pair", "beams=12", "runtime.estimate_period_s=1000")
    port = _free_port()
    heard = []
    # the watcher listens and subscribes first, the mission connects to it: no first beam
    # can go out before the subscription is there (a watcher that connected 0.3 s after
    # the start missed it once the agents started faster)
    watcher = zenoh.open(zenoh_config("peer", listen=[f"tcp/127.0.0.1:{port}"]))
    try:
        sub = watcher.declare_subscriber(
            "swarm/pair/estimate", lambda s: heard.append(protocol.decode(protocol.Estimate, s.payload.to_bytes())))
        conf = zenoh_config("peer", connect=[f"tcp/127.0.0.1:{port}"])
        summary = await run_local(setup, tmp_path / "run", speedup=100, conf=conf)
        await asyncio.sleep(0.2)
        sub.undeclare()
    finally:
        watcher.close()
    assert summary["beams"] == 12
    assert heard[-1].n_state == setup.world.n_state
    assert [e.beams for e in heard] == [1, 12]


@pytest.fixture
async def pair_bus():
    """pair.yaml's Setup, a Bus on a peer session of its own, and the mission's keys."""
    session = open_session(zenoh_config("peer"))
    try:
        yield setup_of("pair"), Bus(session, asyncio.get_running_loop()), protocol.Keys("pair")
    finally:
        session.close()


async def test_duplicate_agent_ids_are_refused(pair_bus):
    setup, bus, keys = pair_bus
    first = make_agent("uav", "uav0", setup, bus, keys, None)
    await first.claim()
    second = make_agent("uav", "uav0", setup, bus, keys, None)
    with pytest.raises(protocol.InputError, match="uav uav0: another agent with this id is alive"):
        await second.claim()
    first.close()
    await asyncio.sleep(0.05)
    await second.claim()  # free again once the first is gone
    second.close()


def test_duplicate_agent_on_the_bus_via_the_cli(tmp_path):
    port = _free_port()
    router = subprocess.Popen([sys.executable, "-m", "swarm.cli", "router", "-l", f"tcp/127.0.0.1:{port}"],
                              cwd=REPO, stderr=subprocess.PIPE, text=True)
    try:
        args = [sys.executable, "-m", "swarm.cli", "agent", "ugv", "--id", "ugv0", "configs/missions/pair.yaml",
                "-e", f"tcp/127.0.0.1:{port}"]
        watcher = None
        deadline = time.time() + 30
        while watcher is None and time.time() < deadline:  # the router takes a moment to listen
            try:
                watcher = zenoh.open(zenoh_config("client", connect=[f"tcp/127.0.0.1:{port}"]))
            except Exception:
                time.sleep(0.2)
        first = subprocess.Popen(args, cwd=REPO, stderr=subprocess.PIPE, text=True)
        while time.time() < deadline:  # until the first one holds its token
            if list(watcher.liveliness().get("swarm/pair/alive/ugv/ugv0", timeout=1.0)):
                break
            time.sleep(0.2)
        watcher.close()
        second = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=60)
        assert second.returncode == 2
        assert "ugv ugv0: another agent with this id is alive" in second.stderr
        assert len(second.stderr.strip().splitlines()) == 1
        first.terminate()
        first.wait(10)
    finally:
        router.terminate()
        router.wait(10)


@pytest.mark.wall_clock(nice=0)  # 4.6-4.9 s on a quiet machine: little to spare
@pytest.mark.parametrize("mode_args", [["-e"], ["--mode", "peer", "-e"]])
def test_unreachable_endpoint_is_a_clear_error_within_5_s(mode_args):
    port = _free_port()
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "swarm.cli", "agent", "uav", "--id", "uav0",
                        "configs/missions/pair.yaml", *mode_args, f"tcp/127.0.0.1:{port}"],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    elapsed = time.monotonic() - t0
    assert p.returncode == 2
    assert f"cannot open a session to tcp/127.0.0.1:{port}" in p.stderr
    assert elapsed < 5.0 + 3.0  # + interpreter start-up; the connect itself gives up at 3 s


def test_ctrl_c_while_agent_processes_start(tmp_path):
    """Ctrl-C right after the launcher starts the agents, before any of them can stop
    cleanly: the run ends as interrupted (130), with no agent's traceback, within seconds."""
    import signal

    proc = subprocess.Popen([sys.executable, "-m", "swarm.cli", "run", "configs/missions/pair.yaml",
                             "--processes", "--out", str(tmp_path / "run")], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
    deadline = time.monotonic() + 60
    while len(children.read_text().split()) < 4 and time.monotonic() < deadline:  # the 4 agents
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    t0 = time.monotonic()
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "interrupted" in stderr and "Traceback" not in stderr, stderr
    assert time.monotonic() - t0 < 30


def test_more_vehicles_than_the_map_can_place(tmp_path):
    p = subprocess.run([sys.executable, "-m", "swarm.cli", "run", "configs/missions/free_3x5.yaml",
                        "--set", "swarm.ugvs=300", "--out", str(tmp_path / "r")], cwd=REPO,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "300 rovers and 5 drones need 300 start cells" in p.stderr
    assert not (tmp_path / "r").exists()


async def test_vehicle_refuses_goals_outside_its_geofence(pair_bus):
    setup, bus, keys = pair_bus
    agent = make_agent("uav", "uav0", setup, bus, keys, None)
    for pos, words in (((30.0, 5.0, 5.0), "outside the area"), ((5.5, 5.5, 0.5), "below the safe altitude")):
        assert words in agent.refuse(protocol.Goal(1, pos, None, 0.0))
    assert agent.refuse(protocol.Goal(1, (5.5, 5.5, 9.5), None, 0.0)) is None
    rover = make_agent("ugv", "ugv0", setup, bus, keys, None)
    assert "not a free ground cell" in rover.refuse(protocol.Goal(1, (0.5, 0.5, 0.5), None, 0.0))


@pytest.mark.parametrize("extra", [[], ["--processes"]], ids=["one-process", "processes"])
def test_ctrl_c_stops_swarm_run_cleanly(tmp_path, extra):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "swarm.cli", "run", "configs/missions/pair.yaml",
                             "--speedup", "20", "--out", str(out), *extra], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    csv_path = out / "beams.csv"
    # up to 120 s: on a loaded machine the agent processes took over 60 s to start
    code, stderr = interrupt_when(proc, lambda: csv_path.exists() and len(csv_path.read_text().splitlines()) > 4,
                                  timeout_s=120.0)
    assert code == 130, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and 3 <= summary["beams"] < 200
    assert len(rows_of(out)) == summary["beams"]
