"""A short mission over impaired links: every agent's Zenoh TCP link to the router through a
Toxiproxy proxy of its own.

    python bench/links.py [--cases clean,latency,...] [--runs 3] [--beams 30] [--speedup 2]
                          [--cfg KEY:VALUE ...] [--json FILE]

Two rover-drone pairs (``configs/missions/pairs2.yaml``, static beams: no sweeps) in
multi-process mode, a router and one spawned Zenoh client per agent
(``agents.launch.run_processes``), each client connected to its own proxy in front of the
router. The cases (:data:`CASES`):

- ``clean``: the proxies, no toxic;
- ``latency``: 100 +/- 50 ms each way on every link;
- ``bandwidth``: 128 kbit/s (16 KB/s) each way on every link;
- ``blackhole``: uav0's link drops everything for 30 s (``timeout`` toxic), then is restored;
- ``reset``: the allocator's link is reset (``reset_peer``; kept 0.5 s, so that its first
  reconnection is reset too);
- ``slicer``: tdlas_ugv0's link sliced into 16 +/- 8-byte writes, 100 us apart;
- ``all``: every one of these at once (the black-hole and the reset start together).

Timed faults start once ``--fault-after`` beams are in ``beams.csv``. For each run the report
says whether the mission completed, whether the readings published (valid records in the
sensors' durable logs) equal the beams in the estimate, and whether any vehicle flew on to a
goal the allocator had voided (:func:`stale_goals`, from the vehicles' and the allocator's
events); and the detection and recovery times of the timed faults, mission and wall time.
Bounded: every mission ends by its beams or by :data:`MAX_MISSION_S` of mission time; all
traffic stays on 127.0.0.1.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from agents.journal import readings_published  # noqa: E402
from agents.launch import run_processes  # noqa: E402
from bench.toxiproxy import Toxiproxy  # noqa: E402
from swarm.bus import LEASE_MS  # noqa: E402
from swarm.build import build  # noqa: E402
from swarm.config import load_mission_config  # noqa: E402
from swarm.runlog import read_beams, read_events  # noqa: E402


@dataclass(frozen=True)
class Toxic:
    """A toxic on ``link`` (an agent id, or ``*`` for every agent's link), both ways."""

    link: str
    kind: str
    attributes: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Fault:
    """A toxic added once the mission has ``after`` beams, removed ``hold_s`` wall seconds later."""

    toxic: Toxic
    hold_s: float


LATENCY = Toxic("*", "latency", {"latency": 100, "jitter": 50})
BANDWIDTH = Toxic("*", "bandwidth", {"rate": 16})  # KB/s: 128 kbit/s
SLICER = Toxic("tdlas_ugv0", "slicer", {"average_size": 16, "size_variation": 8, "delay": 100})
BLACKHOLE = Fault(Toxic("uav0", "timeout", {"timeout": 0}), 30.0)
RESET = Fault(Toxic("allocator", "reset_peer", {"timeout": 0}), 0.5)

MAX_MISSION_S = 900
"""Every mission ends by then on its clock, done or not (a 30-beam one takes 90-180 s)."""

CASES: dict[str, tuple[tuple[Toxic, ...], tuple[Fault, ...]]] = {
    "clean": ((), ()),
    "latency": ((LATENCY,), ()),
    "bandwidth": ((BANDWIDTH,), ()),
    "blackhole": ((), (BLACKHOLE,)),
    "reset": ((), (RESET,)),
    "slicer": ((SLICER,), ()),
    "all": ((LATENCY, BANDWIDTH, SLICER), (BLACKHOLE, RESET)),
}


def _links(toxic: Toxic, agents) -> list[str]:
    return [aid for _, aid in agents] if toxic.link == "*" else [toxic.link]


STOPS = ("arrived", "allocator_gone", "task_failed", "link_lost")
"""A vehicle's events after which it no longer flies toward its goal."""


def stale_goals(out: Path, vehicles, speedup: float) -> dict:
    """How long any vehicle flew toward a goal the allocator had voided.

    The allocator voids a vehicle's tasks when it takes it out of the plan (its ``lost``
    event). From then on the vehicle must not fly toward a goal sent before: it holds when
    it finds itself cut off from the allocator (``allocator_gone``), and flies only goals
    sent after. A vehicle still moving at a loss, or starting a goal sent before it, flies
    a stale goal until it holds, arrives, fails or gets a newer goal. Returns the longest
    such flight per vehicle in wall seconds (0.0: none), and how often a vehicle started a
    goal older than one it had started before.
    """
    lost = read_events(out / "events.jsonl", "lost")
    worst, reordered = {}, 0
    for vid in vehicles:
        ev = read_events(out / "agents" / f"{vid}.events.jsonl")
        goals = [e for e in ev if e["event"] == "goal"]
        reordered += sum(b["sent_s"] < a["sent_s"] for a, b in zip(goals, goals[1:]))
        longest = 0.0
        for loss in (e for e in lost if e["vehicle"] == vid):
            t_lost = loss["time_s"]
            before = [e for e in ev if e["time_s"] <= t_lost and e["event"] in ("goal", *STOPS)]
            stale_from = t_lost if before and before[-1]["event"] == "goal" else None
            for e in (e for e in ev if e["time_s"] > t_lost):
                old_goal = e["event"] == "goal" and e["sent_s"] < t_lost
                if stale_from is None and old_goal:
                    stale_from = e["time_s"]
                elif stale_from is not None and (e["event"] in STOPS or e["event"] == "goal" and not old_goal):
                    longest = max(longest, (e["time_s"] - stale_from) / speedup)
                    stale_from = None
            if stale_from is not None:  # never stopped: it flew the stale goal to the end
                longest = float("inf")
        worst[vid] = round(longest, 3)
    return {"longest_stale_goal_s": worst, "goals_out_of_order": reordered}


def _first(events, after: float, **match) -> float | None:
    for e in events:
        if e["wall_s"] >= after and all(e.get(k) == v for k, v in match.items()):
            return e["wall_s"]
    return None


def timings(out: Path, faults: list[dict], vehicles) -> dict:
    """Detection and recovery of each timed fault (wall seconds): ``detect_s`` from the fault
    to the allocator taking its vehicle out (a reset allocator: to the first vehicle holding
    for want of it), ``vehicle_detect_s`` to the cut-off agent's own vehicle holding,
    ``recover_s`` from the restore to the vehicle back in the plan (the allocator: the last
    vehicle back) and ``working_s`` to its next goal."""
    allocator = read_events(out / "events.jsonl")
    res = {}
    for f in faults:
        link, t0, t1 = f["link"], f["at"], f["restored"]
        r: dict = {}
        if link == "allocator":
            gone = [t for v in vehicles
                    if (t := _first(read_events(out / "agents" / f"{v}.events.jsonl"), t0, event="allocator_gone"))]
            r["detect_s"] = min(gone) - t0 if gone else None
            backs = [e["wall_s"] for e in allocator if e["event"] == "back" and e["wall_s"] >= t0]
            r["recover_s"] = max(backs) - t1 if backs else None
        else:
            lost = _first(allocator, t0, event="lost", vehicle=link)
            r["detect_s"] = None if lost is None else lost - t0
            own = read_events(out / "agents" / f"{link}.events.jsonl")
            gone = _first(own, t0, event="allocator_gone")
            r["vehicle_detect_s"] = None if gone is None else gone - t0
            back = _first(allocator, t1, event="back", vehicle=link)
            r["recover_s"] = None if back is None else back - t1
            work = _first(own, t1, event="goal")
            r["working_s"] = None if work is None else work - t1
        res[f"{f['kind']} {link}"] = {k: (None if v is None else round(v, 3)) for k, v in r.items()}
    return res


def run_case(name: str, out: Path, beams: int = 30, speedup: float = 2.0, fault_after: int = 5,
             zenoh_cfg: tuple[str, ...] = (), overrides: tuple[str, ...] = (), mission: str = "pairs2",
             toxics: tuple[Toxic, ...] | None = None, faults: tuple[Fault, ...] | None = None) -> dict:
    """One mission of case ``name`` (or of ``toxics`` and ``faults`` given here) on
    ``configs/missions/<mission>.yaml``; returns its report (see the module docstring)."""
    static, timed = CASES[name] if toxics is None and faults is None else (toxics or (), faults or ())
    # static beams: with sweeps a "beam" is also each reading taken while a drone flies, and
    # 30 of them can come from one or two tasks of one pair
    cfg = load_mission_config(REPO / "configs" / "missions" / f"{mission}.yaml",
                              [f"name=links_{name}", f"beams={beams}", "strategy.sweep=false",
                               f"max_mission_time_s={MAX_MISSION_S}", *overrides])
    setup = build(cfg)
    applied: list[dict] = []
    with Toxiproxy() as tp:
        def route(endpoint: str, agents) -> dict:
            upstream = endpoint.split("/", 1)[1]
            where = {aid: "tcp/" + tp.proxy(aid, upstream) for _, aid in agents}
            for t in static:
                for aid in _links(t, agents):
                    tp.add(aid, t.kind, **t.attributes)
            return where

        def inject():
            deadline = time.monotonic() + 600
            path = out / "beams.csv"
            while time.monotonic() < deadline and (not path.exists() or len(read_beams(path)) < fault_after):
                time.sleep(0.05)
            threads = [threading.Thread(target=hold, args=(f,), daemon=True) for f in timed]
            for t in threads:
                t.start()
            for t in threads:
                t.join()

        def hold(f: Fault):
            t = f.toxic
            names = tp.add(t.link, t.kind, **t.attributes)
            at = time.time()
            time.sleep(f.hold_s)
            tp.remove(t.link, *names)
            applied.append({"link": t.link, "kind": t.kind, "at": at, "restored": time.time()})

        injector = threading.Thread(target=inject, daemon=True)
        t_wall = time.perf_counter()
        summary = run_processes(setup, out, speedup, on_start=lambda procs: injector.start() if timed else None,
                                route=route, zenoh_cfg=zenoh_cfg)
        wall_s = time.perf_counter() - t_wall
        if timed:
            injector.join(5)
    published = readings_published(out)
    report = {
        "case": name, "beams_target": beams, "speedup": speedup,
        "completed": not summary["interrupted"] and summary["beams"] >= beams,
        "beams_in_estimate": summary["beams"], "readings_published": published,
        "readings_equal_beams": published == summary["beams"] == summary["readings"],
        "mission_time_s": round(summary["mission_time_s"], 1), "wall_s": round(wall_s, 1),
        "vehicles_lost": summary["vehicles_lost"], "tasks_reassigned": summary["tasks_reassigned"],
        "tasks_timed_out": len(read_events(out / "events.jsonl", "task_timed_out")),
        "restarts": summary["restarts"], "faults_applied": len(applied) == len(timed),
        **stale_goals(out, [*setup.ugvs, *setup.uavs], speedup),
        "timings": timings(out, applied, [*setup.ugvs, *setup.uavs]),
    }
    report["fresh_goals"] = (report["goals_out_of_order"] == 0 and
                             all(v <= 2 * LEASE_MS / 1000 for v in report["longest_stale_goal_s"].values()))
    return report


def _median(values):
    values = [v for v in values if v is not None]
    return None if not values else round(statistics.median(values), 2)


def table(reports: list[dict]) -> str:
    """The Markdown table of docs/reliability.md: medians over the runs of each case; for
    each timed fault (see :func:`timings`), its detection, from the restore to the vehicle
    back in the plan (a reset allocator: every vehicle) and to its next goal."""
    by_case: dict[str, list[dict]] = {}
    for r in reports:
        by_case.setdefault(r["case"], []).append(r)
    clean = _median([r["mission_time_s"] for r in by_case.get("clean", [])])
    lines = ["| case | runs | completed | readings = beams | fresh goals | mission time, s | vs clean | "
             "wall, s | fault: detected / back in the plan / at work, s |", "|---|---|---|---|---|---|---|---|---|"]
    for case, rs in by_case.items():
        mt = _median([r["mission_time_s"] for r in rs])
        faults = []
        for name in dict.fromkeys(k for r in rs for k in r["timings"]):
            got = [r["timings"][name] for r in rs if name in r["timings"]]
            d, b, w = (_median([g.get(k) for g in got]) for k in ("detect_s", "recover_s", "working_s"))
            faults.append(f"{name}: {d} / {b}" + (f" / {w}" if w is not None else ""))
        cost = "" if clean in (None, 0) or mt is None else f"{100 * (mt / clean - 1):+.0f} %"
        lines.append(f"| {case} | {len(rs)} | {sum(r['completed'] for r in rs)}/{len(rs)} | "
                     f"{sum(r['readings_equal_beams'] for r in rs)}/{len(rs)} | "
                     f"{sum(r['fresh_goals'] for r in rs)}/{len(rs)} | {mt} | {cost} | "
                     f"{_median([r['wall_s'] for r in rs])} | {'; '.join(faults)} |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    ap.add_argument("--runs", type=int, default=3, help="runs per case (the table gives medians)")
    ap.add_argument("--beams", type=int, default=30)
    ap.add_argument("--speedup", type=float, default=2.0)
    ap.add_argument("--fault-after", type=int, default=5, help="beams before the timed faults start")
    ap.add_argument("--cfg", action="append", default=[], metavar="KEY:VALUE",
                    help="a Zenoh setting for the router and every agent (repeatable)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a mission config override")
    ap.add_argument("--json", metavar="FILE", help="append each run's report here, one JSON line each")
    ap.add_argument("--table", metavar="FILE", help="only print the table of the reports in FILE (from --json)")
    args = ap.parse_args()
    if args.table:
        print(table([json.loads(line) for line in Path(args.table).read_text().splitlines() if line]))
        return 0
    cases = args.cases.split(",")
    for c in cases:
        if c not in CASES:
            print(f"links: error: case {c!r}, expected one of {', '.join(CASES)}", file=sys.stderr)
            return 2
    reports = []
    with tempfile.TemporaryDirectory(prefix="links-") as tmp:
        for run in range(args.runs):
            for case in cases:
                r = run_case(case, Path(tmp) / f"{case}-{run}", args.beams, args.speedup, args.fault_after,
                             tuple(args.cfg), tuple(args.set))
                r["zenoh_cfg"] = args.cfg
                reports.append(r)
                print(json.dumps(r), flush=True)
                if args.json:
                    with open(args.json, "a") as f:
                        f.write(json.dumps(r) + "\n")
    print(table(reports))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
