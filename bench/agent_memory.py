"""Memory and CPU of each agent process: 16 pairs with ``--processes`` complete a mission.

    python bench/agent_memory.py [--config configs/missions/pairs4.yaml] [--pairs 16]
                                 [--beams 400] [--speedup 5] [--repeats 3]

Runs N rover-drone pairs of ``--config`` in multi-process mode (a router and 4N + 1 agent
processes: N rovers, N drones, N sensors and the allocator, each a spawned Zenoh client),
checks that the mission completes (every beam measured, not interrupted, no restarts; else
it exits with status 1), and reports per role the median over ``--repeats`` runs of: the median and the largest peak
RSS (``VmHWM``) among its processes, the median RSS at the mission's end, and the CPU its processes used over the mission
(CPU seconds from the start of the mission to its end / wall seconds, as % of one core).
The target for a vehicle or sensor process is 80 MB (a Raspberry Pi with 2 GB).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.probe import run_probed  # noqa: E402

ROLES = ("ugv", "uav", "sensor", "allocator")
MIB = 1.048576  # MB per MiB: figures in MB (10^6 bytes), as the 80 MB target


def one_run(config: str, n: int, beams: int, speedup: float, out: Path) -> dict:
    sets = [f"swarm.ugvs={n}", f"swarm.uavs={n}", f"beams={beams}", "runtime.startup_timeout_s=600"]
    summary, probe, t0, t1 = run_probed(config, sets, out, speedup, observe=False)
    first, last = probe.window(t0, t1)
    dt = last[0] - first[0]
    per = {r: {"hwm": [], "cpu": [], "rss": []} for r in ROLES}
    for pid, (role, _aid) in probe.roles().items():
        peak = probe.peak.get(pid)
        if peak:
            per[role]["hwm"].append(peak["hwm_mib"] * MIB)
        if pid in first[2] and pid in last[2]:
            per[role]["cpu"].append(100 * (last[2][pid]["cpu_s"] - first[2][pid]["cpu_s"]) / dt)
            per[role]["rss"].append(last[2][pid]["rss_mib"] * MIB)  # at the mission's end
    ok = summary.get("beams") == beams and not summary.get("interrupted") and not summary.get("restarts")
    return {"per": per, "ok": ok, "beams": summary.get("beams"), "dt": dt,
            "mission_s": summary.get("mission_time_s"), "startup_s": t0 - probe.samples[0][0]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="configs/missions/pairs4.yaml", help="mission config (default pairs4.yaml)")
    ap.add_argument("--pairs", type=int, default=16, help="rover-drone pairs (default 16: 49 agent processes)")
    ap.add_argument("--beams", type=int, default=400, help="beams the mission must complete (default 400)")
    ap.add_argument("--speedup", type=float, default=5.0, help="mission clock / real time (default 5)")
    ap.add_argument("--repeats", type=int, default=3, help="missions; medians reported (default 3)")
    args = ap.parse_args()
    print(f"# bench/agent_memory.py: {args.pairs} pairs of {args.config}, {args.beams} beams at speedup "
          f"{args.speedup:g}, --processes; {platform.machine()}, {os.cpu_count()} cores, load "
          f"{os.getloadavg()[0]:.1f} at start, {time.strftime('%Y-%m-%d %H:%M')}")
    runs = []
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory(prefix="agent-memory-") as tmp:
            r = one_run(args.config, args.pairs, args.beams, args.speedup, Path(tmp) / "run")
        runs.append(r)
        print(f"run: {'complete' if r['ok'] else 'NOT complete'}, {r['beams']} beams, mission "
              f"{r['mission_s']:.0f} s, {r['dt']:.0f} s of wall time sampled, start-up {r['startup_s']:.0f} s",
              flush=True)
    print(f"\n{sum(r['ok'] for r in runs)}/{len(runs)} missions complete\n")
    print("| process | count | peak RSS, median (MB) | peak RSS, largest (MB) | RSS at the end, median (MB) "
          "| CPU per process, median (% of a core) |")
    print("|---|---|---|---|---|---|")
    for role in ROLES:
        def over_runs(key, pick=statistics.median):
            return statistics.median(pick(r["per"][role][key]) for r in runs)
        print(f"| {role} | {len(runs[0]['per'][role]['hwm'])} | {over_runs('hwm'):.1f} | {over_runs('hwm', max):.1f} "
              f"| {over_runs('rss'):.1f} | {over_runs('cpu'):.1f} |")
    if not all(r["ok"] for r in runs):
        sys.exit("a mission did not complete (beams missing, interrupted, or an agent restarted)")


if __name__ == "__main__":
    main()
