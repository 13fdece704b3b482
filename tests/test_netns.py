"""Agents on separate hosts: Linux network namespaces joined by veth pairs to a bridge.

One namespace for the router and the allocator (the rover's computer runs both in the
field), one for each rover, drone and sensor agent, and one more holding the bridge, so that
nothing is added to the machine's own namespace but the namespaces themselves. Every
namespace has one veth end with a private address in 10.213.0.0/24 (the bridge's end has
none); the test creates them with names unique to the run and deletes them afterwards,
failed or not. Each agent is started as on its own computer, ``ip netns exec NS python -m
swarm.cli agent ...``, with its Zenoh endpoints and scouting interface given explicitly:
only these addresses (and each namespace's loopback) are used.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from agents.journal import readings_published
from tests.conftest import THESIS

REPO = Path(__file__).resolve().parents[1]
SUBNET = "10.213.0"
AGENTS = (("ugv", "ugv0"), ("ugv", "ugv1"), ("uav", "uav0"), ("uav", "uav1"),
          ("sensor", "tdlas_ugv0"), ("sensor", "tdlas_ugv1"))
# the thesis planner, the cheapest allocator (the test is about the links, not the method),
# and static beams: with sweeps one pair's readings in flight could be all 12 beams
MISSION = ["name=netns", "beams=12", "runtime.speedup=40", "strategy.sweep=false", *THESIS]

pytestmark = [
    pytest.mark.skipif(os.geteuid() != 0, reason="network namespaces need root"),
    pytest.mark.skipif(shutil.which("ip") is None, reason="no `ip` (iproute2): apt-get install iproute2"),
]


def _ip(*args: str) -> None:
    done = subprocess.run(["ip", *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {done.stderr.strip()}")


class Hosts:
    """Namespaces ``<tag>-<host>`` on one bridge; ``addr[host]`` is the host's address."""

    def __init__(self, names: list[str]):
        self.tag = "ps" + secrets.token_hex(3)  # interface names: at most 15 characters
        self.hub = f"{self.tag}-hub"
        self.made: list[str] = []
        self.addr: dict[str, str] = {}
        self.ns: dict[str, str] = {}
        self._netns_add(self.hub)
        _ip("-n", self.hub, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.hub, "link", "set", "br0", "up")
        for i, name in enumerate(names):
            ns = self.ns[name] = f"{self.tag}-{name}"
            self._netns_add(ns)
            inner, outer = f"{self.tag}i{i}", f"{self.tag}o{i}"
            _ip("link", "add", inner, "netns", ns, "type", "veth", "peer", "name", outer, "netns", self.hub)
            _ip("-n", self.hub, "link", "set", outer, "master", "br0", "up")
            _ip("-n", ns, "link", "set", inner, "name", "eth0")
            self.addr[name] = f"{SUBNET}.{i + 1}"
            _ip("-n", ns, "addr", "add", f"{self.addr[name]}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")
            # multicast scouting goes out on the bridge, nowhere else
            _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", "eth0")

    def _netns_add(self, ns: str) -> None:
        _ip("netns", "add", ns)
        self.made.append(ns)

    def start(self, host: str, *argv: str, log: Path) -> subprocess.Popen:
        """``python -m swarm.cli ARGV`` inside host's namespace, output to ``log``."""
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
        with open(log, "w") as f:
            return subprocess.Popen(["ip", "netns", "exec", self.ns[host], sys.executable, "-m", "swarm.cli", *argv],
                                    cwd=REPO, env=env, stdout=f, stderr=subprocess.STDOUT)

    def remove(self) -> None:
        """Delete every namespace made (their veths and the bridge go with them)."""
        for ns in reversed(self.made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        self.made.clear()


@pytest.fixture
def hosts():
    made = None
    try:
        made = Hosts(["router"] + [aid for _, aid in AGENTS])
        yield made
    finally:
        if made is not None:
            made.remove()
        # even a constructor that failed half-way leaves nothing behind
        left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        if made is not None:
            assert made.tag not in left, left


def _mission(hosts: Hosts, out: Path, zenoh: dict[str, list[str]], router: list[str] | None) -> dict:
    """The 2-pair mission with each agent in its namespace; ``zenoh[host]``: its Zenoh flags."""
    config = str(REPO / "configs" / "missions" / "pairs2.yaml")
    sets = [a for s in MISSION for a in ("--set", s)]
    procs = []
    logs = out / "stdout"
    logs.mkdir(parents=True)
    run = out / "run"
    try:
        if router is not None:
            procs.append(hosts.start("router", "router", *router, log=logs / "router.txt"))
        for role, aid in AGENTS:
            # each host its own folder, as on its own computer (a sensor's log is in its own)
            procs.append(hosts.start(aid, "agent", role, "--id", aid, config, *sets, "--out", str(out / aid),
                                     *zenoh[aid], log=logs / f"{aid}.txt"))
        allocator = hosts.start("router", "agent", "allocator", "--id", "allocator", config, *sets,
                                "--out", str(run), *zenoh["router"], log=logs / "allocator.txt")
        procs.append(allocator)
        try:
            code = allocator.wait(timeout=150)
        except subprocess.TimeoutExpired:
            code = None
        stdout = {p.name: p.read_text()[-600:] for p in logs.iterdir()}
        assert code == 0, json.dumps(stdout, indent=1)
        return json.loads((run / "summary.json").read_text())
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _check(summary: dict, out: Path) -> None:
    assert not summary["interrupted"] and summary["beams"] == 12
    published = sum(readings_published(out / f"tdlas_ugv{i}") for i in (0, 1))
    assert summary["beams"] == summary["readings"] == published
    # both pairs measured: every host took part
    beams = (out / "run" / "beams.csv").read_text()
    assert "ugv0" in beams and "ugv1" in beams and "uav0" in beams and "uav1" in beams


def test_a_two_pair_mission_runs_with_every_agent_on_its_own_host_as_a_client_of_the_router(hosts, tmp_path):
    router = f"tcp/{hosts.addr['router']}:7447"
    zenoh = {h: ["-e", router] for h in hosts.ns}
    summary = _mission(hosts, tmp_path, zenoh, router=["-l", router])
    _check(summary, tmp_path)


def test_a_two_pair_mission_runs_with_peers_that_find_each_other_by_multicast_scouting(hosts, tmp_path):
    # no endpoint to connect to: each peer listens on its own address and finds the others
    # by scouting on the bridge (eth0, the namespace's only interface besides loopback)
    zenoh = {h: ["--mode", "peer", "-l", f"tcp/{hosts.addr[h]}:7447", "--cfg", "scouting/multicast/enabled:true",
                 "--cfg", 'scouting/multicast/interface:"eth0"'] for h in hosts.ns}
    summary = _mission(hosts, tmp_path, zenoh, router=None)
    _check(summary, tmp_path)
