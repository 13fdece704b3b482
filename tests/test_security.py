"""Security on real Zenoh TLS links over loopback: who may join, and what each may say."""

import json
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agents.launch import run_processes
from swarm import protocol, security
from swarm.build import build
from swarm.bus import open_session, zenoh_config
from swarm.config import load_mission_config
from swarm.errors import InputError

REPO = Path(__file__).resolve().parents[1]
MISSION = REPO / "configs" / "missions" / "pairs2.yaml"


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _swarm(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "swarm.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=60, cwd=cwd)


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    """A mission CA with certificates for the router and pairs2's agents, another CA, and a
    secure router made from `swarm acl`'s config."""
    d = tmp_path_factory.mktemp("pki")
    assert _swarm("certs", "init", d / "certs").returncode == 0
    agents = ["router", "allocator", "ugv0", "ugv1", "uav0", "uav1", "tdlas_ugv0", "tdlas_ugv1"]
    r = _swarm("certs", "issue", d / "certs", *[a for agent in agents for a in ("--agent", agent)])
    assert r.returncode == 0, r.stderr
    assert _swarm("certs", "init", d / "other").returncode == 0
    assert _swarm("certs", "issue", d / "other", "--agent", "uav0").returncode == 0
    endpoint = f"tls/127.0.0.1:{_port()}"
    r = _swarm("acl", MISSION, "--certs", d / "certs", "--listen", endpoint, "--out", d / "router.json5")
    assert r.returncode == 0, r.stderr
    router = open_session(zenoh_config(None, config_file=str(d / "router.json5")))
    yield d, endpoint
    router.close()


def _client(d: Path, folder: str, agent: str, endpoint: str):
    return open_session(zenoh_config("client", connect=[endpoint], settings={
        "transport/link": security.tls_settings(d / folder, agent, router=False)}))


def test_certificates_name_their_agent_and_keys_are_private(pki):
    from cryptography import x509

    d, _ = pki
    cert = x509.load_pem_x509_certificate((d / "certs" / "uav1.pem").read_bytes())
    assert cert.subject.rfc4514_string() == "CN=uav1"
    ca = x509.load_pem_x509_certificate((d / "certs" / "ca.pem").read_bytes())
    assert cert.issuer == ca.subject
    assert stat.S_IMODE((d / "certs" / "uav1.key").stat().st_mode) == 0o600


def test_a_client_without_a_certificate_is_refused(pki):
    d, endpoint = pki
    with pytest.raises(InputError, match="cannot open a session"):
        open_session(zenoh_config("client", connect=[endpoint.replace("tls/", "tcp/")]))
    with pytest.raises(InputError, match="cannot open a session"):  # TLS, but no client certificate
        open_session(zenoh_config("client", connect=[endpoint], settings={"transport/link": {
            "protocols": ["tls"], "tls": {"root_ca_certificate": str(d / "certs" / "ca.pem")}}}))


def test_a_client_with_a_certificate_from_another_ca_is_refused(pki):
    d, endpoint = pki
    with pytest.raises(InputError, match="cannot open a session"):
        _client(d, "other", "uav0", endpoint)


@pytest.mark.wall_clock(nice=5)
def test_a_drone_may_publish_only_its_own_keys(pki):
    d, endpoint = pki
    keys = protocol.Keys("pairs2")
    allocator = _client(d, "certs", "allocator", endpoint)
    uav1 = _client(d, "certs", "uav1", endpoint)
    uav0 = _client(d, "certs", "uav0", endpoint)
    sensor = _client(d, "certs", "tdlas_ugv0", endpoint)
    heard = []
    try:
        subs = [allocator.declare_subscriber(k, lambda s: heard.append(str(s.key_expr)))
                for k in (keys.state("uav"), keys.status("uav"))]
        uav1_heard = []
        subs += [uav1.declare_subscriber(k, lambda s: uav1_heard.append(str(s.key_expr)))
                 for k in (keys.goal("uav", "uav1"), keys.control())]
        # a sensor trying to listen to uav1's goals is refused too
        spy = []
        subs.append(sensor.declare_subscriber(keys.goal("uav", "uav1"), lambda s: spy.append(1)))
        time.sleep(0.5)
        uav0.put(keys.state("uav", "uav0"), b"own state")
        uav0.put(keys.state("uav", "uav1"), b"spoofed state")
        uav0.put(keys.status("uav", "uav1"), b"spoofed status")
        uav0.put(keys.goal("uav", "uav1"), b"a goal")
        uav0.put(keys.control(), b"a stop")
        allocator.put(keys.goal("uav", "uav1"), b"the allocator's goal")
        time.sleep(0.8)
        assert heard == [keys.state("uav", "uav0")]
        assert uav1_heard == [keys.goal("uav", "uav1")]  # only the allocator's goal arrived
        assert spy == []
    finally:
        for s in (sensor, uav0, uav1, allocator):
            s.close()


def test_swarm_acl_names_every_agent_of_the_mission():
    setup = build(load_mission_config(MISSION))
    acl = security.acl_policy(protocol.Keys("pairs2"), list(setup.ugvs), list(setup.uavs),
                              {protocol.sensor_id(u): u for u in setup.ugvs})
    assert {s["id"] for s in acl["subjects"]} == {"allocator", "ugv0", "ugv1", "uav0", "uav1",
                                                  "tdlas_ugv0", "tdlas_ugv1"}
    assert acl["default_permission"] == "deny"
    # only the allocator may publish goals and tasks; sensors only measurements and their status
    puts = {r["id"].split()[0]: r["key_exprs"] for r in acl["rules"] if r["messages"] == ["put"]}
    assert [a for a, k in puts.items() if any("/goal" in x or "/task/" in x for x in k)] == ["allocator"]
    assert puts["tdlas_ugv1"] == ["swarm/pairs2/measurement/tdlas_ugv1/*", "swarm/pairs2/sensor/tdlas_ugv1/status"]
    json.dumps(acl)


def test_the_secure_mission_completes(tmp_path):
    setup = build(load_mission_config(REPO / "configs" / "missions" / "pair.yaml", ["name=secure", "beams=12"]))
    summary = run_processes(setup, tmp_path / "run", speedup=100, secure=True)
    assert summary["beams"] == 12 and not summary["interrupted"] and summary["restarts"] == {}
    assert (tmp_path / "run" / "certs" / "uav0.pem").exists()
