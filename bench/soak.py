"""Soak test: a multi-process mission under a stream of agent faults.

    python bench/soak.py [--pairs 8] [--minutes 60] [--speedup 20] [--every-min 2] [--allocator-kills 2]

N rover-drone pairs (random beams, M0-0/centred) run in multi-process mode (a router and
one spawned Zenoh client per agent, restarted when they die, as a service manager would)
for a set mission time. Every ``--every-min`` simulated minutes a random vehicle or sensor
agent is killed (SIGKILL) or frozen (SIGSTOP for 1-5 s of wall time); the allocator is
killed ``--allocator-kills`` times, evenly spread. The report: readings published (valid
records in the sensors' durable logs) against beams in the final estimate (must be
equal), tasks taken from lost vehicles and re-planned, the longest detection time (fault to
the allocator taking the vehicle out of the plan), the allocator's longest takeover, and
whether the mission finished. A fault while the allocator is down counts from when it is
back; one that heals before then (the agent restarted, or thawed) is ridden out, as is a
freeze shorter than the lease.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from agents.journal import readings_published  # noqa: E402
from agents.launch import run_processes  # noqa: E402
from swarm.bus import LEASE_MS  # noqa: E402
from swarm.build import build  # noqa: E402
from swarm.config import load_mission_config  # noqa: E402
from swarm.runlog import read_beams, read_events  # noqa: E402


def _mission_epoch(out: Path) -> float | None:
    """The wall time the mission clock started at (the allocator's ``started`` event); None
    before that."""
    started = read_events(out / "events.jsonl", "started")
    return started[0]["epoch_s"] if started else None


class Injector(threading.Thread):
    """Kills or freezes agents of a running ``run_processes`` mission on a schedule."""

    def __init__(self, procs: dict, out: Path, speedup: float, minutes: float, every_min: float,
                 allocator_kills: int, seed: int):
        super().__init__(daemon=True)
        self.procs, self.out, self.speedup = procs, out, speedup
        self.minutes, self.every_min, self.allocator_kills = minutes, every_min, allocator_kills
        self.rng = random.Random(seed)
        self.faults: list[dict] = []
        self.stop = threading.Event()

    def run(self) -> None:
        # faults come every `every_min` minutes of the mission clock from the mission's start
        # (its epoch), not from when a first beam shows: on a busy machine that comes seconds
        # later, and the last fault would fall past the mission's end
        while (t0 := _mission_epoch(self.out)) is None:
            if self.stop.wait(0.05):
                return
        n = int(self.minutes // self.every_min)
        kill_at = {round((k + 1) * n / (self.allocator_kills + 1)) for k in range(self.allocator_kills)}
        for k in range(1, n):
            if self.stop.wait(max(0.0, t0 + k * self.every_min * 60 / self.speedup - time.time())):
                return
            if k in kill_at:
                self._fault(("allocator", "allocator"), "kill")
                continue
            # among the running agents: one killed a moment ago may not be restarted yet
            alive = sorted(k for k, p in self.procs.items() if k[0] != "allocator" and p.is_alive())
            self._fault(self.rng.choice(alive), self.rng.choice(("kill", "freeze")))

    def _fault(self, key, kind: str) -> None:
        deadline = time.time() + 10.0
        while not (p := self.procs[key]).is_alive():     # being restarted by run_processes
            if self.stop.wait(0.05) or time.time() > deadline:
                return
        at = time.time()
        if kind == "kill":
            os.kill(p.pid, signal.SIGKILL)
            self.faults.append({"agent": key, "kind": kind, "at": at})
            return
        hold = self.rng.uniform(1.0, 5.0)
        os.kill(p.pid, signal.SIGSTOP)
        self.faults.append({"agent": key, "kind": kind, "at": at, "held_s": hold})
        self.stop.wait(hold)
        os.kill(p.pid, signal.SIGCONT)


def _vehicle_of(agent) -> str | None:
    role, aid = agent
    if role in ("ugv", "uav"):
        return aid
    if role == "sensor":
        return aid.removeprefix("tdlas_")
    return None


def soak(pairs: int = 8, minutes: float = 60.0, speedup: float = 20.0, every_min: float = 2.0,
         allocator_kills: int = 2, seed: int = 1, out: Path | None = None) -> dict:
    """Run the soak; returns the report (also written to ``out/soak.json``)."""
    out = out or REPO / "runs" / f"{time.strftime('%Y%m%d-%H%M%S')}-soak"
    cfg = load_mission_config(REPO / "configs/sim/random.yaml", [
        "name=soak", f"seed={seed}", "beams=1000000", f"swarm.ugvs={pairs}", f"swarm.uavs={pairs}",
        "scenario.map=M0-0", "scenario.plume=centred", f"max_mission_time_s={minutes * 60}",
        "runtime.startup_timeout_s=120"])
    setup = build(cfg)
    holder = {}

    def on_start(procs):
        holder["inj"] = Injector(procs, out, speedup, minutes, every_min, allocator_kills, seed)
        holder["inj"].start()

    t_wall = time.perf_counter()
    summary = run_processes(setup, out, speedup=speedup, on_start=on_start)
    wall_s = time.perf_counter() - t_wall
    inj = holder["inj"]
    inj.stop.set()
    inj.join(10)

    published = readings_published(out)
    lost = read_events(out / "events.jsonl", "lost")
    taken = sum(e["tasks_voided"] for e in lost)
    resumes = [e["wall_s"] for e in read_events(out / "events.jsonl", "resumed")]
    kills = [f["at"] for f in inj.faults if f["agent"][0] == "allocator"]

    def allocator_back(t: float) -> float | None:
        """When the allocator was back if it was down at ``t`` (killed, not yet resumed)."""
        for k in kills:
            later = [r for r in resumes if r > k]
            if k <= t and (not later or later[0] > t):
                return later[0] if later else None
        return t

    detections, missed, ridden_out = [], 0, 0
    for f in inj.faults:
        vid = _vehicle_of(f["agent"])
        if vid is None:
            continue
        # a detection belongs to this fault if it comes within the freeze and a lease after
        # it; while the allocator is down nobody can detect it, so from when it is back
        held = f.get("held_s", 0.0)
        back = allocator_back(f["at"])
        start = f["at"] if back is None else max(f["at"], back)
        if back is not None and back > f["at"] and f["kind"] == "freeze" and f["at"] + held < back:
            f["detected_after_s"] = None
            ridden_out += 1  # thawed before the allocator was back: nothing to reassign
            continue
        window_end = start + held + LEASE_MS / 1000 + 1.0
        hits = [e["wall_s"] for e in lost if e["vehicle"] == vid and f["at"] - 0.05 <= e["wall_s"] <= window_end]
        f["detected_after_s"] = hits[0] - f["at"] if hits else None
        if hits:
            detections.append(hits[0] - start)
        elif f["kind"] == "freeze" and held < LEASE_MS / 1000:
            ridden_out += 1  # back before its lease ran out: nothing to reassign
        elif back is not None and back > f["at"]:
            ridden_out += 1  # restarted (or thawed) before the allocator was back to see it
        else:
            missed += 1
    takeovers = [min(t for t in resumes if t > k) - k for k in kills if any(t > k for t in resumes)]
    rows = read_beams(out / "beams.csv")
    report = {
        "pairs": pairs, "minutes": minutes, "speedup": speedup, "seed": seed,
        "faults": len(inj.faults),
        "kills": sum(f["kind"] == "kill" for f in inj.faults if f["agent"][0] != "allocator"),
        "freezes": sum(f["kind"] == "freeze" for f in inj.faults),
        "allocator_kills": len(kills),
        "readings_published": published, "beams_in_estimate": summary["beams"],
        "rows_in_beams_csv": len(rows),
        "vehicles_lost": len(lost), "tasks_taken_from_lost_vehicles": taken,
        "longest_detection_s": max(detections, default=None),
        "median_detection_s": sorted(detections)[len(detections) // 2] if detections else None,
        "faults_not_detected": missed, "faults_ridden_out": ridden_out,
        "longest_allocator_takeover_s": max(takeovers, default=None),
        "restarts": summary.get("restarts", {}),
        "mission_finished": not summary["interrupted"],
        "mission_time_s": summary["mission_time_s"], "plume_error": summary["plume_error"],
        "wall_s": wall_s, "run": str(out),
        "fault_log": [{**f, "agent": " ".join(f["agent"])} for f in inj.faults],
    }
    (out / "soak.json").write_text(json.dumps(report, indent=2) + "\n")
    return report


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pairs", type=int, default=8)
    ap.add_argument("--minutes", type=float, default=60.0, help="simulated minutes")
    ap.add_argument("--speedup", type=float, default=20.0)
    ap.add_argument("--every-min", type=float, default=2.0, help="simulated minutes between faults")
    ap.add_argument("--allocator-kills", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    report = soak(args.pairs, args.minutes, args.speedup, args.every_min, args.allocator_kills, args.seed, args.out)
    print(json.dumps({k: v for k, v in report.items() if k != "fault_log"}, indent=2))
    ok = report["mission_finished"] and report["readings_published"] == report["beams_in_estimate"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
