"""configs/deploy: the systemd units run valid swarm commands and the example mission builds."""

import re
import shlex
from pathlib import Path

import pytest

from swarm.build import build
from swarm.cli import parser
from swarm.config import load_mission_config

DEPLOY = Path(__file__).resolve().parents[1] / "configs" / "deploy"
INSTANCES = {"ugv": "ugv0", "uav": "uav0", "sensor": "tdlas_ugv0"}


def _env() -> dict:
    pairs = [line.split("=", 1) for line in (DEPLOY / "plume-swarm.env").read_text().splitlines()
             if line and not line.startswith("#")]
    return dict(pairs)


def _command(unit: Path) -> list[str]:
    line = next(x for x in unit.read_text().splitlines() if x.startswith("ExecStart="))[len("ExecStart="):]
    role = re.search(r"plume-swarm-(\w+)", unit.name).group(1)
    line = line.replace("%i", INSTANCES.get(role, "")).replace("%%", "%")
    env = _env()
    line = re.sub(r"\$\{(\w+)\}", lambda m: env[m.group(1)], line)
    argv = shlex.split(line)
    assert argv[0] == "/opt/plume-swarm/bin/swarm"
    return argv[1:]


@pytest.mark.parametrize("unit", sorted(DEPLOY.glob("*.service")), ids=lambda p: p.name)
def test_every_unit_runs_a_valid_swarm_command(unit):
    args = parser().parse_args(_command(unit))
    if args.func.__name__ == "_cmd_agent":
        assert Path(args.config).name == "field_pair.yaml"
        assert args.connect, "agents on a vehicle are clients of the rover's router"
        assert (args.mavlink is not None) == (args.role in ("ugv", "uav"))
        assert (args.tdlas is not None) == (args.role == "sensor")  # field_pair: runtime.sensor device


def test_the_field_mission_builds_for_real_autopilots():
    setup = build(load_mission_config(DEPLOY / "field_pair.yaml"))
    rt = setup.cfg.runtime
    assert rt.driver == "mavlink" and not rt.emulate and rt.speedup == 1
    assert list(setup.ugvs) == ["ugv0"] and list(setup.uavs) == ["uav0"]


@pytest.mark.xdist_group("mavlink-160-199")  # PX4 emulators, instances 160-199 (tests/conftest.py)
async def test_the_four_field_agents_start_with_no_plume_file_anywhere(tmp_path, monkeypatch):
    """field_pair.yaml names no plume: its allocator, rover, drone and sensor agents start as
    on the vehicles (Zenoh clients of a router, MAVLink to an autopilot each; emulated here),
    the mission starts, both vehicles reach their first beam, and no plume is read. The
    sensor reads a TDLAS device (an emulator on a pseudo-terminal here, which no beam aims
    at: it reports no return, and is healthy)."""
    import asyncio
    import os
    import shutil

    import numpy as np

    from sim.tdlas import SimTDLAS
    from sim.tdlas_device import TdlasEmulator, serve_link

    import swarm.build
    from agents.launch import agent_list, autopilot_instance, emulator_specs, free_port, run_agent
    from sim.autopilot import Px4Emulator
    from swarm import protocol
    from swarm.build import load_truth
    from swarm.bus import Bus, open_session, zenoh_config
    from swarm.config import SCENARIO_DIR

    site = tmp_path / "site"  # the map only: no plumes/ here, and none is to be read anywhere
    (site / "maps").mkdir(parents=True)
    shutil.copy(SCENARIO_DIR / "maps" / "M0-0.png", site / "maps")

    def no_plume(*args):
        raise AssertionError(f"a field agent read a plume: {args}")
    monkeypatch.setattr(swarm.build, "load_plume_npy", no_plume)
    cfg = load_mission_config(DEPLOY / "field_pair.yaml", [f"scenario.dir={site}", "runtime.speedup=10"])
    setup = build(cfg)
    assert cfg.scenario.plume is None and load_truth(setup) is None

    base = 160 + os.getpid() % 38  # autopilot instances base, base + 1 in 160-199 (tests/conftest.py)
    specs = emulator_specs(setup, 10.0)
    links = {}
    for spec in specs:
        role, aid = next((r, a) for r, a in agent_list(setup) if r in ("ugv", "uav")
                         and autopilot_instance(setup, r, a) == spec["instance"])
        spec["instance"] += base
        links[aid] = f"udp:127.0.0.1:{14540 + spec['instance']}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(zenoh_config("router", listen=[endpoint]))
    observer = open_session(zenoh_config("client", connect=[endpoint]))
    bus = Bus(observer, asyncio.get_running_loop())
    statuses = bus.subscribe("swarm/field_pair/*/*/status")
    emulators = [await Px4Emulator(**spec).start() for spec in specs]
    device = TdlasEmulator(SimTDLAS(setup.world, np.zeros(setup.world.n_state), "bresenham", "matched", 100.0,
                                    0.0, np.random.default_rng(0)), speedup=10.0)
    tdlas_link, fds = await serve_link(device, "pty")
    out = tmp_path / "runs"
    agents = [asyncio.create_task(run_agent(role, aid, cfg, zenoh_config("client", connect=[endpoint]),
                                            out / aid, mavlink=links.get(aid),
                                            tdlas_link=tdlas_link if role == "sensor" else None))
              for role, aid in agent_list(setup)]
    clocks, arrived = [], {}
    try:
        deadline = asyncio.get_running_loop().time() + 60
        while asyncio.get_running_loop().time() < deadline and not (len(clocks) == 4 and len(arrived) == 2):
            for a in agents:
                assert not a.done() or a.exception() is None, a.exception()
            try:
                batch = await asyncio.wait_for(statuses.batch(), 0.5)
            except asyncio.TimeoutError:
                batch = []
            for _, payload, _ in batch:
                s = protocol.decode(protocol.Status, payload)
                if s.event == "arrived" and s.task_id is not None:
                    arrived.setdefault(s.id, s.task_id)
            # every agent that joined the mission answers on its clock key with its start
            clocks = [protocol.decode(protocol.Control, p) for p in await bus.get("swarm/field_pair/clock/**")]
    finally:
        for a in agents:
            a.cancel()
        await asyncio.gather(*agents, return_exceptions=True)
        for emu in emulators:
            await emu.stop()
        await device.close()
        for fd in fds:
            os.close(fd)
        bus.close()
        observer.close()
        router.close()
    assert len(clocks) == 4 and len({c.epoch_s for c in clocks}) == 1, clocks
    assert set(arrived) == {"ugv0", "uav0"} and len(set(arrived.values())) == 1  # both at the first beam
    run = out / "allocator"
    assert "plume: null" in (run / "config.yaml").read_text()
    assert not (run / "truth.npy").exists()
