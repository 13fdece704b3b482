"""The import rule of docs/architecture.md: arrows run one way.

Every import in swarm/, agents/ and sim/ (at the top of a module or inside a function) is
read with ``ast`` and checked against the rules below.
"""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

ALGORITHMS = ("swarm/world.py", "swarm/beams.py", "swarm/estimate.py", "swarm/plan/", "swarm/mission/")
"""The pure core: what the planner, the allocation and the reconstruction are made of."""

RULES = (
    # (modules, may not import, except these modules, why)
    (("swarm/",), ("agents", "sim"), ("swarm/cli.py",),
     "the core is driven, it drives nothing: only the composition root, swarm/cli.py, wires a "
     "Setup to the fast simulator or the agents"),
    (("sim/",), ("agents",), (),
     "simulations stand in for the world the agents live in; they do not depend on the agents"),
    (("agents/",), ("sim",), ("agents/launch.py", "agents/drivers/simulated.py"),
     "a real driver never imports its emulator; only the launcher (which wires simulated "
     "sensors, drivers and emulators for `swarm run`) and the simulated driver use sim/"),
    (ALGORITHMS, ("agents", "sim", "swarm.config", "swarm.build", "swarm.runlog", "swarm.recording",
                  "swarm.report", "swarm.study", "swarm.cli", "swarm.bus", "swarm.protocol",
                  "swarm.security", "zenoh", "asyncio", "msgpack", "yaml", "pydantic"), (),
     "the algorithms know no config file, run folder, transport or event loop: they take "
     "built objects and return values"),
    (("swarm/autopilot_modes.py", "swarm/errors.py", "swarm/links.py"), ("swarm", "agents", "sim"), (),
     "leaf modules of facts import nothing of the project"),
)


def imports_of(source: str, module: str) -> set[str]:
    """Every module name ``source`` (the text of ``module``, dotted) imports."""
    names = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against the importing package
                parent = module.split(".")[:-node.level]
                base = ".".join(parent + ([base] if base else []))
            names.add(base)
            names.update(f"{base}.{a.name}" for a in node.names)
    return names


def _matches(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def violations(path: str, source: str) -> list[str]:
    """The rules that module ``path`` (relative to the repository) breaks."""
    module = path.removesuffix(".py").removesuffix("/__init__").replace("/", ".")
    found = []
    names = imports_of(source, module)
    for who, banned, exempt, why in RULES:
        if not any(path == w or (w.endswith("/") and path.startswith(w)) for w in who) or path in exempt:
            continue
        bad = sorted(n for n in names if any(_matches(n, b) for b in banned) and not _matches(n, module))
        if bad:
            found.append(f"{path} imports {', '.join(bad)}: {why}")
    return found


def _modules():
    return sorted(str(p.relative_to(REPO)) for d in ("swarm", "agents", "sim") for p in (REPO / d).rglob("*.py"))


@pytest.mark.parametrize("path", _modules())
def test_every_module_keeps_the_import_rule(path):
    assert violations(path, (REPO / path).read_text()) == []


@pytest.mark.parametrize("path, source", [
    ("agents/drivers/mavlink.py", "from sim.autopilot import MAIN_OFFBOARD"),
    ("swarm/study.py", "def f():\n    from sim.fastsim import FastSim\n"),
    ("swarm/build.py", "import agents.launch"),
    ("sim/fastsim.py", "from agents import launch"),
    ("swarm/mission/core.py", "from swarm.config import MissionConfig"),
    ("swarm/plan/cost.py", "from ..bus import Bus"),
    ("swarm/autopilot_modes.py", "from swarm.errors import InputError"),
])
def test_a_module_that_breaks_the_rule_is_caught(path, source):
    assert violations(path, source)


def test_the_exempt_modules_may_do_what_they_are_for():
    assert violations("swarm/cli.py", "from sim.fastsim import FastSim") == []
    assert violations("agents/launch.py", "from sim.tdlas import SimTDLAS") == []
    assert violations("swarm/mission/core.py", "from swarm.estimate import Reconstruction") == []


def test_a_vehicle_or_sensor_agent_process_imports_no_scipy():
    """Their process must fit a small companion computer (docs/benchmarks.md: 80 MB); scipy
    alone would add some 27 MB, Pillow (the map PNG: swarm.world reads it itself) 6 MB. A real process, as ``run_processes`` spawns one: the
    launcher's module, the mission built without planners, a rover, a drone, a field
    sensor (no instrument) and a simulated one, which takes a reading, made on a session."""
    import subprocess
    import sys

    code = """
import asyncio, sys
from agents.launch import make_agent
from swarm import protocol
from swarm.build import build, load_truth
from swarm.bus import Bus, open_session, zenoh_config
from swarm.config import load_mission_config

async def main():
    setup = build(load_mission_config('configs/missions/pair.yaml'), planners=False)
    session = open_session(zenoh_config('peer'))
    try:
        bus = Bus(session, asyncio.get_running_loop())
        for role, aid in (('ugv', 'ugv0'), ('uav', 'uav0'), ('sensor', 'tdlas_ugv0')):
            make_agent(role, aid, setup, bus, protocol.Keys('pair'), None)
        simulated = make_agent('sensor', 'tdlas_ugv0', setup, bus, protocol.Keys('pair'), None,
                               truth=load_truth(setup))
        assert simulated.tdlas.read('ugv0', 'uav0', [5.5, 5.5, 0.5], [12.5, 9.5, 4.5], 0.0)[0] > 0
        assert simulated.tdlas.read_window('ugv0', 'uav0', [5.5, 5.5, 0.5], [[12.5, 9.5, 4.5], [12.5, 10.5, 4.5]],
                                           [12.5, 10.0, 4.5], 0.0)[0] > 0
    finally:
        session.close()
asyncio.run(main())
print(sorted(m for m in sys.modules if m.split('.')[0] in ('scipy', 'ortools', 'rerun', 'matplotlib', 'PIL')))
"""
    p = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "[]"
