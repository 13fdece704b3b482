"""The onboard install: vehicle and sensor agents run without the planner extra's packages.

A subprocess hides OR-Tools, rerun and matplotlib (as a base install leaves them out) and
builds every onboard agent of a MAVLink mission; the allocator then fails with a one-line
hint to install the extra."""

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

HIDE = '''
import sys
class Hide:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("ortools", "rerun", "matplotlib"):
            raise ImportError(f"No module named {name!r} (hidden: onboard install)")
sys.meta_path.insert(0, Hide())
'''


def _run(code: str):
    return subprocess.run([sys.executable, "-c", HIDE + code], capture_output=True, text=True, timeout=120,
                          cwd=REPO)


def test_vehicle_and_sensor_agents_need_no_planner_packages():
    r = _run('''
import asyncio
from agents.launch import make_agent
from swarm import protocol
from swarm.build import build
from swarm.bus import Bus, open_session, zenoh_config
from swarm.config import load_mission_config
setup = build(load_mission_config("configs/missions/mavlink_pair.yaml", ["swarm.ugvs=2", "swarm.uavs=2"]))
async def main():
    session = open_session(zenoh_config("peer"))
    bus = Bus(session, asyncio.get_running_loop())
    for role, aid in (("ugv", "ugv0"), ("uav", "uav1"), ("sensor", "tdlas_ugv1")):
        make_agent(role, aid, setup, bus, protocol.Keys("onboard"), None)
    session.close()
asyncio.run(main())
heavy = sorted(m for m in sys.modules if m.split(".")[0] in ("ortools", "rerun", "matplotlib"))
print("heavy:", heavy)
''')
    assert r.returncode == 0, r.stderr
    assert "heavy: []" in r.stdout


def test_the_allocator_without_the_planner_extra_says_what_to_install(tmp_path):
    r = _run(f'''
from swarm.cli import main
sys.exit(main(["agent", "allocator", "--id", "allocator", "configs/missions/pair.yaml",
               "--out", {str(tmp_path / "run")!r}]))
''')
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "swarm: error: rerun is not installed (the allocator, simulator, recording and reports need it): "
        "pip install 'plume-swarm[planner]'"]
    assert not (tmp_path / "run").exists()  # failed before writing anything
