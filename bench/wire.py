"""Bytes on the wire: what each agent's Zenoh link to the router carries, by message kind.

    python bench/wire.py [--config configs/missions/pairs4.yaml] [--pairs 1,4,16]
                         [--mission-s 60] [--speedup 1] [--repeats 3] [--no-observer]

Runs N rover-drone pairs of ``--config`` (``--set swarm.ugvs=N swarm.uavs=N``) in
multi-process mode (``swarm run --processes``: a router, one Zenoh client process per
agent) for ``--mission-s`` of mission time at ``--speedup`` (1: real time, what a radio
link carries in the field), and reports, per N, the median over ``--repeats`` runs of:

- per agent role, the bytes per second its TCP link to the router carries each way (from
  the kernel's socket counters, ``ss``: Zenoh's framing, keys, declarations, queries,
  replies and keep-alives included; TCP/IP headers not);
- per message kind (state, goal, status, task, measurement, estimate, control, log),
  the messages and payload bytes seen by a client subscribed to the whole key space (a
  ground station watching everything; ``--no-observer`` leaves it out, and then only the
  kinds that someone subscribes to travel past the router): messages per second, mean
  payload, bytes per beam;
- the framing overhead of a vehicle's link: the bytes its socket sent over the payload
  bytes it published.

Zenoh's shared memory is off (``--shm`` leaves it on): between processes of one host it
carries every message over 3 KiB (the estimate) past the sockets, which hosts on a radio
link cannot do.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.probe import run_probed  # noqa: E402

KINDS = ("state", "goal", "status", "task", "measurement", "estimate", "control", "log", "clock")
ROLES = ("ugv", "uav", "sensor", "allocator")


def one_run(config: str, n: int, mission_s: float, speedup: float, observe: bool, out: Path,
            shm: bool = False, extra: list[str] = ()) -> dict:
    # a long start-up allowance: 49 processes importing at once on a small machine take a while
    sets = [f"swarm.ugvs={n}", f"swarm.uavs={n}", f"max_mission_time_s={mission_s}", "beams=100000",
            "runtime.startup_timeout_s=600", *extra]
    summary, probe, t0, t1 = run_probed(config, sets, out, speedup, observe=observe,
                                        **({"zenoh_cfg": ()} if shm else {}))
    first, last = probe.window(t0 + 1.0, t1)  # from just after the start to the end
    dt = last[0] - first[0]
    roles = probe.roles()
    links = {r: [] for r in ROLES}
    for pid, (role, _aid) in roles.items():
        if pid in first[1] and pid in last[1]:
            sent = (last[1][pid][0] - first[1][pid][0]) / dt
            recv = (last[1][pid][1] - first[1][pid][1]) / dt
            links[role].append((sent, recv))
    kinds = {}
    for kind in KINDS:
        got = [b for t, b in probe.payload.get(kind, []) if first[0] <= t <= last[0]]
        kinds[kind] = (len(got) / dt, sum(got) / dt, statistics.mean(got) if got else 0.0)
    beams_per_s = None
    beams = [b for b in _beam_times(out) if first[0] <= b <= last[0]]
    beams_per_s = len(beams) / dt
    return {"n": n, "dt": dt, "links": links, "kinds": kinds, "beams_per_s": beams_per_s,
            "beams": summary.get("beams"), "observe": observe}


def _beam_times(out: Path) -> list[float]:
    """Wall time of each beam: the allocator's started epoch plus mission time / speedup."""
    from swarm.runlog import read_beams, read_events

    started = read_events(out / "events.jsonl", "started")[0]
    return [started["epoch_s"] + float(r["time_s"]) / started["speedup"] for r in read_beams(out / "beams.csv")]


def med(values):
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


def report(n: int, runs: list[dict]) -> str:
    lines = [f"\n## {n} pair(s): {len(runs)} run(s), {med([r['dt'] for r in runs]):.0f} s of wall time "
             f"sampled each, {med([r['beams_per_s'] for r in runs]):.2f} beams/s in all"]
    lines.append("\n| agent | links | sent B/s | received B/s | total B/s |\n|---|---|---|---|---|")
    for role in ROLES:
        per = [(statistics.median(s for s, _ in r["links"][role]), statistics.median(v for _, v in r["links"][role]))
               for r in runs if r["links"][role]]
        if per:
            s, v = med([p[0] for p in per]), med([p[1] for p in per])
            lines.append(f"| {role} (median agent) | {len(runs[0]['links'][role])} | {s:.0f} | {v:.0f} | {s + v:.0f} |")
    totals = [sum(s + v for role in ROLES for s, v in r["links"][role]) for r in runs]
    lines.append(f"| all links, sum | | | | {med(totals):.0f} |")
    if runs[0]["observe"]:
        lines.append("\n| kind | msgs/s (all) | mean payload B | payload B/s (all) | per vehicle B/s | B per beam |"
                     "\n|---|---|---|---|---|---|")
        for kind in KINDS:
            rate, bps, mean = (med([r["kinds"][kind][i] for r in runs]) for i in range(3))
            if not rate:
                continue
            per_beam = med([r["kinds"][kind][1] / r["beams_per_s"] for r in runs if r["beams_per_s"]])
            per_vehicle = bps / (2 * n) if kind in ("state", "goal", "status") else None
            lines.append(f"| {kind} | {rate:.1f} | {mean:.0f} | {bps:.0f} | "
                         f"{'-' if per_vehicle is None else f'{per_vehicle:.0f}'} | {per_beam:.0f} |")
        # framing: what a vehicle's socket sent over the payload it published (state, status)
        over = []
        for r in runs:
            published = (r["kinds"]["state"][1] + r["kinds"]["status"][1]) / (2 * n)
            sent = statistics.median(s for role in ("ugv", "uav") for s, _ in r["links"][role])
            over.append(sent / published if published else None)
        lines.append(f"\nvehicle link: socket bytes sent / payload bytes published = {med(over):.2f}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="configs/missions/pairs4.yaml", help="mission config (default pairs4.yaml)")
    ap.add_argument("--pairs", default="1,4,16", help="comma-separated pair counts (default 1,4,16)")
    ap.add_argument("--mission-s", type=float, default=60.0, help="mission time per run (default 60 s)")
    ap.add_argument("--speedup", type=float, default=1.0, help="mission clock / real time (default 1: the field)")
    ap.add_argument("--repeats", type=int, default=3, help="runs per pair count; medians reported (default 3)")
    ap.add_argument("--no-observer", action="store_true", help="no client subscribed to everything")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a config key, e.g. runtime.estimate_period_s=0 (every beam)")
    ap.add_argument("--shm", action="store_true",
                    help="leave Zenoh's shared memory on (one host only: messages over 3 KiB then bypass the sockets)")
    args = ap.parse_args()
    import os
    import platform

    print(f"# bench/wire.py: {args.config}, {args.mission_s:.0f} s of mission time at speedup {args.speedup:g}, "
          f"{' '.join('--set ' + s for s in args.set)}{', ' if args.set else ''}"
          f"observer {'off' if args.no_observer else 'on'}, shared memory {'on' if args.shm else 'off'}; {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f} at start, {time.strftime('%Y-%m-%d %H:%M')}")
    for n in [int(x) for x in args.pairs.split(",")]:
        runs = []
        for k in range(args.repeats):
            with tempfile.TemporaryDirectory(prefix="wire-") as tmp:
                runs.append(one_run(args.config, n, args.mission_s, args.speedup, not args.no_observer,
                                    Path(tmp) / "run", args.shm, args.set))
        print(report(n, runs), flush=True)


if __name__ == "__main__":
    main()
