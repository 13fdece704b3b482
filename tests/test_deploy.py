"""configs/deploy: the systemd units run valid swarm commands and the example mission builds."""

import re
import shlex
from pathlib import Path

import pytest

from swarm.build import build
from swarm.cli import parser
from swarm.config import load_sim_config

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


def test_the_field_mission_builds_for_real_autopilots():
    setup = build(load_sim_config(DEPLOY / "field_pair.yaml"))
    rt = setup.cfg.runtime
    assert rt.driver == "mavlink" and not rt.emulate and rt.speedup == 1
    assert list(setup.ugvs) == ["ugv0"] and list(setup.uavs) == ["uav0"]
