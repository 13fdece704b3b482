"""Mission security: a certificate authority per mission, agent certificates, mutual-TLS
Zenoh configs and an access-control policy derived from the mission config.

Every agent is a Zenoh client of a router that accepts only TLS links with a certificate
from the mission CA, and the router's access control (zenoh's ``access_control``: rules,
subjects matched by certificate common name, policies) lets each agent publish, subscribe,
query and answer only on its own keys (docs/protocol.md, "Security"). Certificates use
ECDSA P-256 and are made with the ``cryptography`` package.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
from pathlib import Path

from swarm.errors import InputError, require
from swarm.protocol import Keys, check_id

ROUTER_ID = "router"
VALID_DAYS = 365
ACL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")
"""zenoh 1.x access-control message kinds."""


# -- certificates ------------------------------------------------------------------------
def _x509():
    require("cryptography")
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    return x509, hashes, serialization, ec, NameOID


def _write_key(path: Path, key) -> None:
    _, _, serialization, _, _ = _x509()
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _write_cert(path: Path, cert) -> None:
    _, _, serialization, _, _ = _x509()
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def init_ca(folder: Path, name: str = "plume-swarm mission") -> Path:
    """Create ``folder/ca.pem`` and ``folder/ca.key`` (refuses to overwrite a CA)."""
    x509, hashes, _, ec, NameOID = _x509()
    folder = Path(folder)
    if (folder / "ca.key").exists():
        raise InputError(f"{folder}: already holds a mission CA (ca.key); use another folder")
    folder.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"{name} CA")])
    now = dt.datetime.now(dt.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=VALID_DAYS))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(False, False, False, False, False, True, True, False, False), critical=True)
            .sign(key, hashes.SHA256()))
    _write_key(folder / "ca.key", key)
    _write_cert(folder / "ca.pem", cert)
    return folder / "ca.pem"


def issue(folder: Path, agent: str, hosts: tuple[str, ...] = ("localhost", "127.0.0.1")) -> tuple[Path, Path]:
    """Issue ``folder/<agent>.pem`` and ``.key`` signed by the folder's CA, CN = ``agent``.

    ``hosts`` become subject alternative names (the router's certificate must name the
    address clients connect to)."""
    x509, hashes, serialization, ec, NameOID = _x509()
    folder = Path(folder)
    check_id(agent, "--agent")
    try:
        ca_key = serialization.load_pem_private_key((folder / "ca.key").read_bytes(), None)
        ca = x509.load_pem_x509_certificate((folder / "ca.pem").read_bytes())
    except FileNotFoundError:
        raise InputError(f"{folder}: no mission CA (ca.pem, ca.key); run `swarm certs init {folder}` first") from None
    key = ec.generate_private_key(ec.SECP256R1())
    names = []
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    names.append(x509.DNSName(agent))
    now = dt.datetime.now(dt.timezone.utc)
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, agent)]))
            .issuer_name(ca.subject).public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=VALID_DAYS))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.ExtendedKeyUsage([x509.oid.ExtendedKeyUsageOID.SERVER_AUTH,
                                                  x509.oid.ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
            .sign(ca_key, hashes.SHA256()))
    _write_key(folder / f"{agent}.key", key)
    _write_cert(folder / f"{agent}.pem", cert)
    return folder / f"{agent}.pem", folder / f"{agent}.key"


# -- Zenoh configs -----------------------------------------------------------------------
def tls_settings(folder: Path, agent: str, router: bool) -> dict:
    """``transport/link`` settings for mutual TLS with ``folder``'s CA as ``agent``."""
    folder = Path(folder).resolve()
    tls = {"root_ca_certificate": str(folder / "ca.pem"), "enable_mtls": True,
           "connect_certificate": str(folder / f"{agent}.pem"),
           "connect_private_key": str(folder / f"{agent}.key"),
           "verify_name_on_connect": True}
    if router:
        tls.update(listen_certificate=str(folder / f"{agent}.pem"), listen_private_key=str(folder / f"{agent}.key"))
    return {"protocols": ["tls"], "tls": tls}


def acl_policy(keys: Keys, ugvs: list[str], uavs: list[str], sensors: dict[str, str]) -> dict:
    """The router's ``access_control`` block: default deny; each agent's ingress limited
    to its own keys (publications, subscriptions, queries, queryables, tokens); the router
    delivers to an agent only what that agent was allowed to ask for.

    Parameters
    ----------
    keys : Keys of the mission
    ugvs, uavs : vehicle ids
    sensors : sensor id -> its rover's id
    """
    r = keys.root
    rules, subjects, policies = [], [], []

    def grant(agent: str, **allowed) -> None:
        ids = []
        for message, exprs in allowed.items():
            if exprs:
                rid = f"{agent} {message}"
                rules.append({"id": rid, "permission": "allow", "flows": ["ingress"],
                              "messages": [message], "key_exprs": sorted(set(exprs))})
                ids.append(rid)
        subjects.append({"id": agent, "cert_common_names": [agent]})
        policies.append({"id": f"policy {agent}", "rules": ids + ["deliver"], "subjects": [agent]})

    rules.append({"id": "deliver", "permission": "allow", "flows": ["egress"], "messages": list(ACL_MESSAGES),
                  "key_exprs": [f"{r}/**"]})
    alive = [f"{r}/alive/**"]
    for kind, ids in (("ugv", ugvs), ("uav", uavs)):
        for v in ids:
            own_queryables = [keys.state(kind, v), keys.clock(kind, v)]
            grant(v, put=[keys.state(kind, v), keys.status(kind, v)],
                  declare_subscriber=[keys.goal(kind, v), keys.control(), keys.estimate()],
                  declare_queryable=own_queryables, reply=own_queryables,
                  query=[f"{r}/clock/**"], liveliness_token=[keys.alive(kind, v)],
                  declare_liveliness_subscriber=[keys.alive("allocator", "allocator")],
                  liveliness_query=alive)
    for s, ugv in sensors.items():
        own_queryables = [keys.log(s), keys.clock("sensor", s)]
        grant(s, put=[keys.measurement(s), keys.status("sensor", s)],
              declare_subscriber=[keys.task(ugv), keys.status("ugv", ugv), keys.status("uav"), keys.control()],
              declare_queryable=own_queryables, reply=own_queryables,
              query=[keys.state("ugv"), keys.state("uav"), f"{r}/clock/**"],
              liveliness_token=[keys.alive("sensor", s)], liveliness_query=alive)
    allocator_queryables = [keys.clock("allocator", "allocator")]
    grant("allocator", put=[keys.goal("ugv", "*"), keys.goal("uav", "*"), keys.task(), keys.estimate(), keys.control()],
          declare_subscriber=[keys.measurement(), keys.status("ugv"), keys.status("uav"),
                              keys.status("sensor"), keys.state("ugv"), keys.state("uav")],
          declare_queryable=allocator_queryables, reply=allocator_queryables,
          query=[f"{r}/log/**", f"{r}/clock/**"], liveliness_token=[keys.alive("allocator", "allocator")],
          declare_liveliness_subscriber=alive, liveliness_query=alive)
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def zenoh_json5(settings: dict) -> str:
    """A Zenoh config file's text (JSON is JSON5)."""
    return json.dumps(settings, indent=2) + "\n"
