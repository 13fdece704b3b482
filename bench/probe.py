"""Watching a multi-process mission from its launcher: bytes per TCP link, payload bytes per
message kind, memory and CPU per agent process.

Used by ``bench/wire.py`` and ``bench/agent_memory.py``. ``run_probed`` runs one mission with
``agents.launch.run_processes`` (a router in this process, one spawned Zenoh client per
agent) and a :class:`Probe` thread that samples, every ``period_s``:

- each agent's TCP link to the router, from the kernel (``ss -tin``: ``bytes_sent`` and
  ``bytes_received`` of the agent's socket, i.e. TCP payload: Zenoh's framing, keys,
  declarations, queries, replies and keep-alives included; TCP/IP headers not);
- each agent process's ``VmRSS`` / ``VmHWM`` (``/proc/<pid>/status``) and CPU time
  (``/proc/<pid>/stat``);

and, with ``observe``, one more Zenoh client here subscribed to the whole mission key
space, counting every sample's payload bytes by message kind (``swarm.protocol`` key
layout). Its own link is left out of the per-agent figures.
"""

from __future__ import annotations

import os
import re
import subprocess
import threading
import time
from collections import defaultdict
from pathlib import Path

CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def message_kind(key: str) -> str:
    """The message kind of a mission key (``swarm/<m>/...``, as swarm.protocol.Keys builds them)."""
    parts = key.split("/")
    if len(parts) >= 5 and parts[2] in ("ugv", "uav"):
        return parts[4]  # state, goal, status
    return parts[2] if len(parts) > 2 else key


def _listen_port(pid: int) -> int:
    """The TCP port this process's Zenoh router listens on (the launcher's only listener)."""
    out = subprocess.run(["ss", "-tlnpH"], capture_output=True, text=True, check=True).stdout
    for line in out.splitlines():
        if f"pid={pid}," in line:
            return int(line.split()[3].rsplit(":", 1)[1])
    raise RuntimeError("the launcher's router is not listening")


_SS_BYTES = re.compile(r"bytes_(sent|received):(\d+)")


def tcp_bytes(port: int) -> dict[int, tuple[int, int]]:
    """{pid: (bytes sent, bytes received)} over every established TCP socket to ``port``."""
    out = subprocess.run(["ss", "-tinpH", "state", "established", f"( dport = :{port} )"],
                         capture_output=True, text=True, check=True).stdout
    per: dict[int, list[int]] = defaultdict(lambda: [0, 0])
    pid = None
    for line in out.splitlines():
        m = re.search(r"pid=(\d+),", line)
        if m:
            pid = int(m.group(1))
            continue
        if pid is not None:
            got = dict(_SS_BYTES.findall(line))
            per[pid][0] += int(got.get("sent", 0))
            per[pid][1] += int(got.get("received", 0))
            pid = None
    return {p: (s, r) for p, (s, r) in per.items()}


def proc_status(pid: int) -> dict:
    """RSS and peak RSS (MiB), CPU seconds (user + system) of a live process; {} if gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return {}
    kb = {k: int(v.split()[0]) for k, v in (ln.split(":", 1) for ln in status.splitlines())
          if k in ("VmRSS", "VmHWM")}
    return {"rss_mib": kb.get("VmRSS", 0) / 1024, "hwm_mib": kb.get("VmHWM", 0) / 1024,
            "cpu_s": (int(stat[11]) + int(stat[12])) / CLOCK_TICKS}


class Probe(threading.Thread):
    """Samples a running ``run_processes`` mission (started from its ``on_start`` hook)."""

    def __init__(self, mission: str, observe: bool = True, period_s: float = 0.5, zenoh_cfg=()):
        super().__init__(daemon=True)
        self.mission, self.observe, self.period_s = mission, observe, period_s
        self.zenoh_cfg = tuple(zenoh_cfg)
        self.procs: dict = {}
        self.samples: list[tuple[float, dict, dict]] = []  # (wall s, {pid: tcp}, {pid: status})
        self.peak: dict[int, dict] = {}  # pid -> the status with the highest VmHWM seen
        self.payload: dict[str, list[tuple[float, int]]] = defaultdict(list)  # kind -> [(wall s, bytes)]
        self.stop = threading.Event()
        self._lock = threading.Lock()

    def start_on(self, procs: dict) -> None:
        self.procs = procs
        self.port = _listen_port(os.getpid())
        self.start()

    def _on_sample(self, sample) -> None:
        n = len(sample.payload.to_bytes())
        with self._lock:
            self.payload[message_kind(str(sample.key_expr))].append((time.time(), n))

    def run(self) -> None:
        session = sub = None
        if self.observe:
            from swarm.bus import open_session, zenoh_config

            session = open_session(zenoh_config("client", connect=[f"tcp/127.0.0.1:{self.port}"],
                                                cfg=list(self.zenoh_cfg)))
            sub = session.declare_subscriber(f"swarm/{self.mission}/**", self._on_sample)
        me = os.getpid()
        try:
            while not self.stop.is_set():
                t = time.time()
                tcp = {p: v for p, v in tcp_bytes(self.port).items() if p != me}
                status = {}
                for p in list(self.procs.values()):
                    s = proc_status(p.pid)
                    if s:
                        status[p.pid] = s
                        if s["hwm_mib"] >= self.peak.get(p.pid, {}).get("hwm_mib", 0):  # not a zombie's 0
                            self.peak[p.pid] = s
                self.samples.append((t, tcp, status))
                self.stop.wait(self.period_s)
        finally:
            if sub is not None:
                sub.undeclare()
            if session is not None:
                session.close()

    def roles(self) -> dict[int, tuple[str, str]]:
        return {p.pid: key for key, p in self.procs.items()}

    def window(self, t0: float, t1: float):
        """The first and last samples inside [t0, t1]."""
        inside = [s for s in self.samples if t0 <= s[0] <= t1]
        if len(inside) < 2:
            raise RuntimeError("the mission was too short to sample")
        return inside[0], inside[-1]


NO_SHM = ("transport/shared_memory/enabled:false",)
"""Zenoh 1.x sends messages over 3 KiB between processes of one host through shared memory
(``transport/shared_memory/transport_optimization``), where no socket sees them; hosts on a
radio link have none, so the probed missions turn it off."""


def run_probed(config: str, sets: list[str], out: Path, speedup: float, observe: bool = True,
               zenoh_cfg: tuple[str, ...] = NO_SHM):
    """One multi-process mission of ``config`` with ``--set`` overrides ``sets``, probed.

    Returns (summary, probe, mission start and end, wall s): the start from the
    allocator's ``started`` event, the end from its ``time_limited`` event, else the last
    beam's."""
    from agents.launch import run_processes
    from swarm.build import build
    from swarm.config import load_mission_config
    from swarm.runlog import read_beams, read_events

    setup = build(load_mission_config(Path(config), sets))
    probe = Probe(setup.cfg.name, observe=observe, zenoh_cfg=zenoh_cfg)
    try:
        summary = run_processes(setup, out, speedup, on_start=probe.start_on, zenoh_cfg=zenoh_cfg)
    finally:
        probe.stop.set()
        if probe.is_alive():
            probe.join(10)
    started = read_events(out / "events.jsonl", "started")
    t_start = started[0]["wall_s"] if started else probe.samples[0][0]
    ended = read_events(out / "events.jsonl", "time_limited")
    if ended:
        t_end = ended[0]["wall_s"]
    else:  # the beams were done: the last one's wall time
        rows = read_beams(out / "beams.csv")
        t_end = started[0]["epoch_s"] + float(rows[-1]["time_s"]) / started[0]["speedup"]
    return summary, probe, t_start, t_end
