"""Starting agents: all in one process on one session, one per process, or just one.

``run_local`` is what ``swarm run`` does by default: every agent of the config in this
process on one embedded Zenoh session (no router, nothing else to start). ``run_processes``
starts a router session here and each agent in its own spawned process as a client of it.
``run_agent`` runs a single agent, as on an onboard computer.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import multiprocessing
import os
import signal
import socket
import sys
import threading
import time
from pathlib import Path

from agents.base import MissionClock
from agents.drivers.simulated import SimDriver
from agents.sensor import SensorAgent
from agents.vehicle import VehicleAgent
from sim.gnss import pose_errors
from sim.kinematics import Battery, Motion
from sim.leaks import plume_over_time
from sim.tdlas import SimInstrument, SimTDLAS
from sim.tdlas_device import run_emulator
from swarm import protocol
from swarm.protocol import sensor_id
from swarm.build import Setup, build, load_truth, make_mission, sensor_rngs
from swarm.bus import LEASE_MS, Bus, open_session, zenoh_config
from swarm.config import MissionConfig, dump, validate
from swarm.errors import InputError
from swarm.runlog import RunFolder, csv_columns
from swarm.threads import child_blas_threads, end_with_launcher

ROLES = ("allocator", "ugv", "uav", "sensor")
SIMULATED_SENSORS = "swarm run (its sensors are simulated)"


def autopilot_instance(setup: Setup, role: str, aid: str) -> int:
    """MAVLink instance of a vehicle: drone j -> j, rover i -> number of drones + i."""
    if role == "uav":
        return list(setup.uavs).index(aid)
    return len(setup.uavs) + list(setup.ugvs).index(aid)


def emulator_specs(setup: Setup, speedup: float) -> list[dict]:
    """Px4Emulator arguments, one per vehicle of a mission with driver mavlink: the vehicles'
    speeds, rates and battery from the config, home at their start cells, and a ground crew
    that swaps a landed drone's battery after ``uav.swap_s``."""
    cfg = setup.cfg
    specs = []
    for role, homes in (("uav", setup.uavs), ("ugv", setup.ugvs)):
        for aid, home in homes.items():
            v = cfg.uav if role == "uav" else cfg.ugv
            specs.append(dict(instance=autopilot_instance(setup, role, aid),
                              vehicle="quad" if role == "uav" else "rover",
                              speed_mps=v.speed_mps, accel_mps2=v.accel_mps2,
                              turn_rate_dps=cfg.uav.yaw_rate_dps if role == "uav" else cfg.ugv.turn_rate_dps,
                              speedup=speedup, home_enu_m=tuple(map(float, home[:2])),
                              flight_time_s=cfg.uav.flight_time_s, swap_s=cfg.uav.swap_s))
    return specs


async def start_emulators(setup: Setup, speedup: float) -> list:
    """One PX4 emulator per vehicle (sim/autopilot), in this process."""
    from sim.autopilot import Px4Emulator

    return [await Px4Emulator(**spec).start() for spec in emulator_specs(setup, speedup)]


def _emulator_process(spec: dict, launcher_pid: int) -> None:
    """Entry point of one spawned emulator process (stops on SIGINT or SIGTERM, and when
    its launcher dies; exits 1 if the emulator crashes, its traceback logged to stderr)."""
    end_with_launcher(launcher_pid)
    from sim.autopilot import Px4Emulator
    from swarm.background import TaskCrashed

    async def main():
        stop = asyncio.Event()
        stop_on_signals(stop)
        emu = await Px4Emulator(**spec).start()
        try:
            await emu.until(stop)
        finally:
            await emu.stop()

    try:
        asyncio.run(main())
    except TaskCrashed:
        raise SystemExit(1) from None


@contextlib.contextmanager
def _sigint_deferred():
    """A Ctrl-C during the block is raised at its end. Raised inside, it could cut the start
    data a spawned child reads (the child dies with a traceback), or leave a started child
    out of the launcher's list (it would outlive the router). Main thread only."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    previous = signal.signal(signal.SIGINT, lambda *_: caught.append(True))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt


def _join_all(procs, timeout_s: float) -> list:
    """Wait for ``procs`` to end, ``timeout_s`` in all (s); returns those still alive."""
    deadline = time.monotonic() + timeout_s
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
    return [p for p in procs if p.is_alive()]


def agent_list(setup: Setup) -> list[tuple[str, str]]:
    """Every (role, id) a mission needs."""
    out = [("allocator", "allocator")]
    out += [("ugv", u) for u in setup.ugvs] + [("uav", a) for a in setup.uavs]
    out += [("sensor", sensor_id(u)) for u in setup.ugvs]
    return out


def sim_tdlas(setup: Setup, truth, index: int, plume=None) -> SimTDLAS:
    """The simulated TDLAS of the mission's ``index``-th rover: its random stream
    (:func:`swarm.build.sensor_rngs`), so the simulated sensor agent and the device emulator
    of that rover draw the same gain error. ``plume``: the moving plume, if it moves
    (``sim.leaks.plume_over_time``)."""
    cfg = setup.cfg
    return SimTDLAS(setup.world, truth, cfg.reconstruction.traversal, cfg.sensor.model, cfg.sensor.beam_range_m,
                    cfg.sensor.noise_std, sensor_rngs(cfg.seed, len(setup.ugvs))[index], cfg.sensor.spec,
                    cfg.sensor.background_ppm, cfg.time.dwell_s, plume)


def make_agent(role: str, aid: str, setup: Setup, bus: Bus, keys: protocol.Keys, log_dir: Path | None,
               run: RunFolder | None = None, on_progress=None, speedup: float | None = None,
               mavlink: str | None = None, truth=None, tdlas_link: str | None = None, plume=None):
    """One agent of the mission. ``mavlink``: a vehicle's autopilot link (default UDP
    14540 + its instance on 127.0.0.1). ``truth``: the true plume, which only a simulated
    sensor (it then simulates its TDLAS) and the allocator (it scores the estimate) are
    given; without it a simulated sensor has no instrument and the allocator reports no
    plume error. ``tdlas_link``: with ``runtime.sensor: device``, the sensor's device link
    (default ``runtime.tdlas_link``). ``plume``: with the truth, the moving plume if it moves
    (``sim.leaks.plume_over_time``: computed once per process, passed to each agent)."""
    cfg = setup.cfg
    clock = MissionClock()
    if role in ("ugv", "uav"):
        homes = setup.ugvs if role == "ugv" else setup.uavs
        if aid not in homes:
            raise InputError(f"--id {aid}: no {role} of that id in the config; expected one of "
                             f"{', '.join(homes)}")
        v = cfg.ugv if role == "ugv" else cfg.uav
        ground = role == "ugv"
        graph = setup.ugv_graph if ground else setup.uav_graph
        motion = Motion(setup.world, graph, cfg.time.model, v.speed_mps, v.accel_mps2,
                        v.turn_rate_dps if ground else v.yaw_rate_dps, ground=ground)
        if cfg.runtime.driver == "mavlink":
            from agents.drivers.mavlink import MavlinkDriver

            home = homes[aid]
            driver = MavlinkDriver(mavlink or 14540 + autopilot_instance(setup, role, aid), (home[0], home[1], 0.0),
                                   hover_m=float(home[2]), ground=ground,
                                   flight_time_s=cfg.uav.flight_time_s or 1080.0,
                                   link_timeout_s=cfg.runtime.link_timeout_s)
        else:
            battery = None if ground else Battery(cfg.uav.flight_time_s, cfg.uav.reserve_s, cfg.uav.swap_s)
            driver = SimDriver(motion, clock, homes[aid], battery)
        return VehicleAgent(role, aid, bus, keys, driver, motion, cfg, setup.world, clock, log_dir)
    if role == "sensor":
        ugvs = {sensor_id(u): u for u in setup.ugvs}
        if aid not in ugvs:
            raise InputError(f"--id {aid}: no sensor of that id; expected one of {', '.join(ugvs)}")
        sweep = None
        if cfg.runtime.sensor == "device":
            from agents.drivers.tdlas import TdlasDevice

            tdlas = TdlasDevice(tdlas_link or cfg.runtime.tdlas_link, cfg.runtime.tdlas_parser,
                                cfg.runtime.tdlas_timeout_s)
        else:
            tdlas = None if truth is None else SimInstrument(sim_tdlas(setup, truth, list(ugvs).index(aid), plume),
                                                             pose_errors(setup) if cfg.pose_errors else None)
        if cfg.strategy.sweep:
            from swarm.sensors import SPECS, sweep_window_s

            sweep = (sweep_window_s(cfg), SPECS[cfg.sensor.spec], cfg.sensor.track_rate_dps)
        return SensorAgent(aid, ugvs[aid], bus, keys, tdlas, cfg.time.dwell_s, clock, log_dir, sweep)
    if role == "allocator":
        # imported here: the allocator brings the estimate and scipy, which the vehicle and
        # sensor processes (they import this module) do without (docs/benchmarks.md)
        from agents.allocator import AllocatorAgent

        mission = make_mission(setup)
        # the true poses of a simulated mission's beams, for beams.csv (its sensors added the errors)
        poses = pose_errors(setup) if truth is not None and cfg.runtime.sensor == "simulated" and cfg.pose_errors \
            else None
        return AllocatorAgent(bus, keys, setup, mission, run, [a for a in agent_list(setup) if a[0] != "allocator"],
                              clock, speedup or cfg.runtime.speedup, log_dir, on_progress,
                              {sensor_id(u): u for u in setup.ugvs}, truth=truth, poses=poses,
                              plume=plume if truth is not None else None)
    raise InputError(f"agent role {role!r}, expected one of {', '.join(ROLES)}")


async def _supervise(agents: list, stop: asyncio.Event, allocator=None, emulators=(), watch=()):
    """Run agents until the allocator is done (or ``stop``); any agent's error, or a crash of
    one of the in-process ``emulators`` or of a ``watch`` task (running until ``stop``),
    stops all."""
    tasks = {asyncio.create_task(a.run(stop)): a for a in agents}
    tasks.update({asyncio.create_task(emu.until(stop)): emu for emu in emulators})
    tasks.update({t: t for t in watch})
    summary = None
    try:
        pending = set(tasks)
        while pending:
            finished, pending = await asyncio.wait(pending, return_when=asyncio.FIRST_COMPLETED)
            for t in finished:
                exc = t.exception()
                if exc is not None:
                    stop.set()
                    raise exc
                if tasks[t] is allocator:
                    summary = t.result()
                    stop.set()
            if allocator is None and stop.is_set():
                break
        return summary
    finally:
        stop.set()
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        for a in agents:
            a.close()


def stop_on_signals(stop: asyncio.Event):
    """Set ``stop`` on SIGINT and SIGTERM (Ctrl-C, systemd), where the loop can."""
    loop = asyncio.get_running_loop()
    try:
        loop.add_signal_handler(signal.SIGINT, stop.set)
        loop.add_signal_handler(signal.SIGTERM, stop.set)
    except (NotImplementedError, RuntimeError):  # not the main thread
        pass


def simulates_sensors(cfg: MissionConfig) -> bool:
    """Whether `swarm run` simulates the TDLAS, as a sensor or behind a device emulator."""
    return cfg.runtime.sensor == "simulated" or cfg.runtime.emulate


async def start_tdlas_emulators(setup: Setup, truth, bus: Bus, keys: protocol.Keys, speedup: float,
                                stop: asyncio.Event, over: str) -> tuple[dict, list]:
    """One TDLAS device emulator per rover (sim/tdlas_device) in this process, aimed from
    the bus, each on a link of kind ``over`` (``tcp:127.0.0.1:0``: a free TCP port each;
    ``pty``: a pseudo-terminal each). Returns (rover id -> the link its sensor reads, the
    emulators' tasks, running until ``stop``)."""
    links, tasks = {}, []
    plume = plume_over_time(setup)
    for i, ugv in enumerate(setup.ugvs):
        ready = asyncio.get_running_loop().create_future()
        tasks.append(asyncio.create_task(run_emulator(
            sim_tdlas(setup, truth, i, plume), ugv, over, bus, keys, speedup, stop,
            on_ready=ready.set_result), name=f"tdlas emulator {ugv}"))
        done, _ = await asyncio.wait([ready, tasks[-1]], return_when=asyncio.FIRST_COMPLETED)
        if not ready.done():
            tasks[-1].result()  # it failed to serve: raise why
        links[ugv] = ready.result()
    return links, tasks


async def run_local(setup: Setup, out_dir: Path, speedup: float | None = None, on_progress=None,
                    conf=None, view_url: str | None = None, tdlas_over: str = "tcp:127.0.0.1:0",
                    tdlas_links: dict | None = None) -> dict:
    """Every agent in this process on one embedded session; returns the summary.

    With ``runtime.sensor: device``: the sensors read ``tdlas_links`` (rover id -> link) if
    given; else, with ``runtime.emulate``, one TDLAS emulator per rover started here on links
    of kind ``tdlas_over`` (:func:`start_tdlas_emulators`); else ``runtime.tdlas_link``."""
    cfg = setup.cfg
    truth = load_truth(setup, need=SIMULATED_SENSORS if simulates_sensors(cfg) else None)
    run = RunFolder(out_dir, dump(cfg), columns=csv_columns(cfg))
    run.record(setup.world, truth, cfg.name, live_url=view_url)
    stop = asyncio.Event()
    stop_on_signals(stop)
    session = open_session(conf or zenoh_config("peer"))
    bus = Bus(session, asyncio.get_running_loop())
    keys = protocol.Keys(cfg.name)
    summary = None
    emulators, tdlas_tasks = [], []
    links = dict(tdlas_links or {})
    try:
        if cfg.runtime.driver == "mavlink" and cfg.runtime.emulate:
            emulators = await start_emulators(setup, speedup or cfg.runtime.speedup)
        if cfg.runtime.sensor == "device" and cfg.runtime.emulate and not links:
            links, tdlas_tasks = await start_tdlas_emulators(setup, truth, bus, keys, speedup or cfg.runtime.speedup,
                                                             stop, tdlas_over)
        sensor_ugv = {sensor_id(u): u for u in setup.ugvs}
        plume = plume_over_time(setup) if truth is not None else None
        agents = [make_agent(role, aid, setup, bus, keys, out_dir / "agents", run, on_progress, speedup,
                             truth=truth if role in ("allocator", "sensor") else None,
                             tdlas_link=links.get(sensor_ugv.get(aid)), plume=plume)
                  for role, aid in agent_list(setup)]
        allocator = agents[0]
        run.log.info("swarm run: %d agents in one process, speedup %.1f", len(agents), allocator.speedup)
        summary = await _supervise(agents, stop, allocator, emulators, tdlas_tasks)
        return summary
    finally:
        for emu in emulators:
            await emu.stop()
        bus.close()
        session.close()
        if summary is None:
            summary = {"interrupted": True, "beams": 0}
        run.finish(summary)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _agent_process(role: str, aid: str, cfg_data: dict, endpoint: str, out_dir: str,
                   speedup: float | None, resume: bool = False, certs: str | None = None,
                   launcher_pid: int | None = None, zenoh_cfg: tuple[str, ...] = ()) -> None:
    """Entry point of one spawned agent process (``certs``: a mutual-TLS client with its
    own certificate from that folder; ``launcher_pid``: it ends when that process dies;
    ``zenoh_cfg``: more Zenoh ``KEY:VALUE`` settings)."""
    if launcher_pid is not None:
        end_with_launcher(launcher_pid)
    from swarm.security import tls_settings

    cfg = validate(MissionConfig, cfg_data, "config")
    settings = {"transport/link": tls_settings(Path(certs), aid, router=False)} if certs else None
    conf = zenoh_config("client", connect=[endpoint], settings=settings,
                        cfg=[f"transport/link/tx/lease:{LEASE_MS}", *zenoh_cfg])
    code = asyncio.run(run_agent(role, aid, cfg, conf, Path(out_dir), speedup=speedup, own_folder=False,
                                 resume=resume))
    raise SystemExit(code)


async def run_agent(role: str, aid: str, cfg: MissionConfig, conf, out_dir: Path | None,
                    speedup: float | None = None, own_folder: bool = True, mavlink: str | None = None,
                    echo: bool = False, resume: bool = False, tdlas_link: str | None = None) -> int:
    """One agent until the mission stops. The allocator writes the run folder. Only the
    allocator and a simulated sensor load the true plume, if the config names one (a field
    mission does not). ``tdlas_link``: a device sensor's link (default runtime.tdlas_link)."""
    setup = build(cfg, planners=role == "allocator")
    sees_truth = role == "allocator" or (role == "sensor" and cfg.runtime.sensor == "simulated")
    truth = load_truth(setup) if sees_truth else None
    stop = asyncio.Event()
    stop_on_signals(stop)
    session = open_session(conf)
    bus = Bus(session, asyncio.get_running_loop())
    keys = protocol.Keys(cfg.name)
    run = None
    try:
        log_dir = out_dir / "agents" if out_dir is not None else None
        if role == "allocator":
            run = RunFolder(out_dir, dump(cfg), columns=csv_columns(cfg)) if own_folder and not resume else \
                RunFolder.open_existing(out_dir, resume=resume, columns=csv_columns(cfg))
            run.record(setup.world, truth, cfg.name)
        agent = make_agent(role, aid, setup, bus, keys, log_dir, run, speedup=speedup, mavlink=mavlink, truth=truth,
                           tdlas_link=tdlas_link, plume=plume_over_time(setup) if truth is not None else None)
        if echo:  # an agent on its own computer: its log also goes to stderr (the journal)
            handler = logging.StreamHandler()
            handler.setFormatter(logging.Formatter("%(levelname)s %(message)s"))
            agent.log.addHandler(handler)
        summary = await _supervise([agent], stop, agent if role == "allocator" else None)
        if run is not None:
            run.finish(summary)
            run = None
        return 0
    finally:
        if run is not None:
            run.finish({"interrupted": True, "beams": 0})
        bus.close()
        session.close()


MAX_RESTARTS = 20
"""Per agent, how often ``run_processes`` restarts a process that died (as systemd would)."""
QUICK_DEATH_S, QUICK_RESTARTS = 5.0, 2
"""An agent that dies within 5 s of starting is restarted at most twice: a crash loop
(bad config, unreachable router) stops the run instead."""


def run_processes(setup: Setup, out_dir: Path, speedup: float | None = None, on_start=None,
                  secure: bool = False, route=None, zenoh_cfg: tuple[str, ...] = ()) -> dict:
    """A router here and each agent in its own spawned process (Zenoh clients).

    ``route(router_endpoint, agents) -> {agent id: endpoint}``: where each agent connects
    instead of the router's endpoint, e.g. a proxy of its own in front of the router
    (bench/links.py puts each agent's link through a Toxiproxy proxy); agents it leaves out
    connect to the router.

    ``secure``: a mission CA and one certificate per agent in ``out_dir/certs``; the router
    accepts only mutual-TLS links and enforces the access-control policy of
    :func:`swarm.security.acl_policy`.

    Like a service manager, it restarts an agent process that dies (non-zero exit, killed):
    a vehicle or sensor agent joins the mission in progress, the allocator resumes it and
    rebuilds the estimate from the sensors' logs. ``on_start(procs)`` is called once every
    process is started (tests use it to kill and freeze agents). ``zenoh_cfg``: Zenoh
    ``KEY:VALUE`` settings for the router and every agent (bench/wire.py turns shared
    memory off, which a radio link does not have)."""
    import json

    cfg = setup.cfg
    if cfg.runtime.sensor == "device" and cfg.runtime.emulate:
        raise InputError("runtime.sensor: device with runtime.emulate: --processes starts no TDLAS "
                         "emulators; run one `swarm tdlas` per rover and set runtime.emulate: false")
    load_truth(setup, need=SIMULATED_SENSORS if simulates_sensors(cfg) else None)  # checked here first
    RunFolder.prepare(out_dir, dump(cfg))
    certs, settings = None, {}
    if secure:
        from swarm import security

        certs = out_dir / "certs"
        security.init_ca(certs, f"plume-swarm {cfg.name}")
        for _, aid in [("router", security.ROUTER_ID)] + agent_list(setup):
            security.issue(certs, aid)
        settings = {"transport/link": security.tls_settings(certs, security.ROUTER_ID, router=True),
                    "access_control": security.acl_policy(protocol.Keys(cfg.name), list(setup.ugvs),
                                                          list(setup.uavs), {sensor_id(u): u for u in setup.ugvs})}
    endpoint = f"{'tls' if secure else 'tcp'}/127.0.0.1:{free_port()}"
    router = open_session(zenoh_config("router", listen=[endpoint],
                                       cfg=[f"transport/link/tx/lease:{LEASE_MS}", *zenoh_cfg],
                                       settings=settings))
    connect = {aid: endpoint for _, aid in agent_list(setup)}
    ctx = multiprocessing.get_context("spawn")
    data = cfg.model_dump(mode="json")
    procs: dict = {}
    emulators = []

    started: dict = {}

    def spawn(role: str, aid: str, resume: bool = False):
        started[(role, aid)] = time.monotonic()
        p = ctx.Process(target=_agent_process, args=(role, aid, data, connect[aid], str(out_dir), speedup, resume,
                                                     None if certs is None else str(certs), os.getpid(),
                                                     tuple(zenoh_cfg)),
                        name=f"swarm-{role}-{aid}")
        with child_blas_threads():  # the agents share the machine: no BLAS thread per core each
            p.start()
        return p

    restarts = {}
    interrupted = False
    try:
        if route is not None:
            connect.update(route(endpoint, agent_list(setup)))
        try:
            with _sigint_deferred():
                if cfg.runtime.driver == "mavlink" and cfg.runtime.emulate:
                    for spec in emulator_specs(setup, speedup or cfg.runtime.speedup):
                        p = ctx.Process(target=_emulator_process, args=(spec, os.getpid()),
                                        name=f"px4-emulator-{spec['instance']}")
                        with child_blas_threads():
                            p.start()
                        emulators.append(p)
                for role, aid in agent_list(setup):
                    procs[(role, aid)] = spawn(role, aid)
            if on_start is not None:
                on_start(procs)
            while True:
                alloc = procs[("allocator", "allocator")]
                alloc.join(0.2)
                if not alloc.is_alive() and alloc.exitcode == 0:
                    break
                for p in emulators:  # a vehicle, not an agent: nothing would bring it back
                    if not p.is_alive() and p.exitcode != 0:
                        raise RuntimeError(f"{p.name} exited with code {p.exitcode}; its traceback "
                                           f"is on stderr")
                for key, p in list(procs.items()):
                    if p.is_alive() or p.exitcode == 0:
                        continue
                    restarts[key] = restarts.get(key, 0) + 1
                    quick = time.monotonic() - started[key] < QUICK_DEATH_S
                    if restarts[key] > MAX_RESTARTS or (quick and restarts[key] > QUICK_RESTARTS):
                        raise RuntimeError(f"agent process {key[0]} {key[1]} died {restarts[key]} times "
                                           f"(last exit code {p.exitcode}); see {out_dir}/agents/")
                    print(f"swarm run: {key[0]} {key[1]} exited with code {p.exitcode}; restarting it",
                          file=sys.stderr)
                    with _sigint_deferred():
                        procs[key] = spawn(*key, resume=key[0] == "allocator")
        except KeyboardInterrupt:
            # passed on as SIGTERM, which a started agent takes as it takes SIGINT and which
            # ends one still importing without a traceback (a terminal's Ctrl-C reaches
            # the children too)
            interrupted = True
            for p in procs.values():
                if p.is_alive():
                    p.terminate()
        _join_all(procs.values(), 10.0)
    finally:
        # SIGTERM stops an agent as SIGINT does; one that does not stop is killed
        for group in (list(procs.values()), emulators):
            for p in group:
                if p.is_alive():
                    p.terminate()
            for p in _join_all(group, 5.0):
                print(f"swarm run: {p.name} did not stop within 5 s of SIGTERM; killed", file=sys.stderr)
                p.kill()
                p.join(1)
        router.close()
    summary_path = out_dir / "summary.json"
    if not summary_path.exists() and interrupted:
        raise KeyboardInterrupt  # before the allocator had a mission to summarise
    if not summary_path.exists():
        raise RuntimeError(f"the allocator wrote no summary; see {out_dir}/agents/allocator.log")
    summary = json.loads(summary_path.read_text())
    summary["restarts"] = {f"{r} {a}": n for (r, a), n in restarts.items()}
    return summary
