"""Installs: a wheel that works without the repository, and the onboard install.

The wheel is built from the repository and installed into a fresh venv outside it; that venv
takes the third-party dependencies from this one's site-packages (a path in a .pth file, so
this venv's editable install of the project is not loaded), and every project file it runs,
configs included, comes from the wheel.

The onboard install: a subprocess hides OR-Tools, rerun and matplotlib (as a base install
leaves them out) and builds every onboard agent of a MAVLink mission; the allocator then
fails with a one-line hint to install the extra."""

import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from swarm.config import MAPS, PLUMES

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(bin folder, a working folder) of a fresh venv with the project's wheel installed."""
    import shutil

    tmp = tmp_path_factory.mktemp("wheel")
    # built from a copy: setuptools builds in the source tree, and a build/ left there could
    # carry stale files into later wheels
    src = tmp / "src"
    shutil.copytree(REPO, src, symlinks=True, ignore=shutil.ignore_patterns(
        ".git", ".venv", "build", "runs", "*.egg-info", "__pycache__", ".hypothesis", ".pytest_cache"))
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    # with this venv's setuptools (the test extra's), so that the test needs no package index
    subprocess.run([*pip, "wheel", str(src), "--no-deps", "--no-build-isolation", "-w", str(tmp / "dist")],
                   cwd=tmp, check=True, capture_output=True, timeout=300)
    (wheel,) = (tmp / "dist").glob("plume_swarm-*.whl")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=60)
    python = venv / "bin" / "python"
    subprocess.run([*pip, "--python", str(python), "install", "--no-deps", "--no-index", str(wheel)], cwd=tmp,
                   check=True, capture_output=True, timeout=120)
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    (Path(site) / "_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    work = tmp / "work"
    work.mkdir()
    return venv / "bin", work


def _installed_run(installed, *args):
    bin_dir, work = installed
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    return subprocess.run([str(bin_dir / args[0]), *args[1:]], cwd=work, env=env, capture_output=True, text=True,
                          timeout=120)


@pytest.mark.xdist_group("wheel")
def test_the_wheel_runs_its_own_code_and_configs(installed):
    bin_dir, _ = installed
    r = _installed_run(installed, "python", "-c", "import agents, sim, swarm.config as c, swarm.study as s; "
                       "print(agents.__file__, sim.__file__, c.__file__, s.load_study('thesis_r')[1], "
                       "c.config_path('configs/missions/pair.yaml'), c.CONFIG_DIR, sep='\\n')")
    assert r.returncode == 0, r.stderr
    paths = [Path(p) for p in r.stdout.split()]
    venv = bin_dir.parent.resolve()
    assert all(p.resolve().is_relative_to(venv) for p in paths), paths
    config_dir = paths[-1]
    assert not config_dir.is_symlink() and (config_dir / "scenarios" / "maps" / "M2-2.png").is_file()
    # a shipped study by name finds its base beside it; the repository's paths name shipped files
    assert paths[3] == config_dir / "studies" / ".." / "sim" / "random.yaml" and paths[3].is_file()
    assert paths[4] == config_dir / "missions" / "pair.yaml"


@pytest.mark.xdist_group("wheel")
def test_the_wheel_simulates_a_shipped_config_on_a_thesis_scenario(installed):
    r = _installed_run(installed, "swarm", "sim", "hourglass_9_4_4", "--set", "beams=50", "--set",
                       "scenario.map=M2-2", "--set", "scenario.plume=side", "-q", "--out", "run")
    assert r.returncode == 0, r.stderr
    import json

    summary = json.loads((installed[1] / "run" / "summary.json").read_text())
    assert summary["beams"] == 50 and summary["scenario"] == "M2-2/side" and 0 < summary["plume_error"] < 1


@pytest.mark.xdist_group("wheel")
def test_the_wheel_lists_the_scenarios_and_explains_its_agent(installed):
    r = _installed_run(installed, "swarm", "scenarios", "list")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()[1:]
    assert len(lines) == len(MAPS) * len(PLUMES) and all(line.rstrip().endswith(" ok") for line in lines)
    r = _installed_run(installed, "swarm", "agent", "--help")
    assert r.returncode == 0, r.stderr
    assert "usage: swarm agent" in r.stdout and "--mavlink" in r.stdout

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
