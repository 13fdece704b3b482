"""The fleet targets over seeds: `swarm study fleet` run once per seed, read together.

    swarm study fleet --set seed=1 --out runs/fleet-seed1     # and seed=2, seed=3, ...
    python bench/fleet_table.py runs/fleet-seed1 runs/fleet-seed2 runs/fleet-seed3

For each scenario and fleet (one pair, 4 pairs, the free swarm of 4 + 4): the time to 0.37
of each seed and their median, and the median over the ratio to one pair's time of the same
seed. Issue 16's targets: 4 pairs at most a third of one pair's time; the free swarm at
least as fast as the 4 pairs. A run that never reached 0.37 counts its whole budget (marked
"not reached"). Prints Markdown (figures for docs/results.md).
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
from pathlib import Path

import yaml


def fleet_of(cfg: dict) -> str:
    sw = cfg["swarm"]
    if sw["ugvs"] == 1 and sw["uavs"] == 1:
        return "1 pair"
    return f"free {sw['ugvs']} + {sw['uavs']}" if sw["mode"] == "free" else f"{sw['ugvs']} pairs"


def load(study: Path) -> dict:
    """{(scenario, fleet): (seconds to 0.37 or the budget, reached)} of one study folder."""
    out = {}
    for row in csv.DictReader(open(study / "results.csv")):
        if row.get("failed"):
            continue
        cfg = yaml.safe_load((study / "runs" / row["run"] / "config.yaml").read_text())
        scen = f"{cfg['scenario']['map']}/{cfg['scenario']['plume']}"
        t = row["time_to_0.37_s"]
        out[(scen, fleet_of(cfg))] = (float(t), True) if t else (float(row["mission_time_s"]), False)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("studies", type=Path, nargs="+", help="swarm study fleet output folders, one per seed")
    args = ap.parse_args()
    for s in args.studies:
        if not (s / "results.csv").is_file():
            print(f"fleet_table: {s} has no results.csv; expected the folder of a finished `swarm study fleet`",
                  file=sys.stderr)
            return 2
    seeds = [load(s) for s in args.studies]
    keys = sorted(set().union(*seeds))
    scenarios = sorted({s for s, _ in keys})
    fleets = sorted({f for _, f in keys}, key=lambda f: (f != "1 pair", f.startswith("free"), f))
    print(f"{len(args.studies)} seeds: " + ", ".join(str(s) for s in args.studies) + "\n")
    print("| scenario | fleet | to 0.37, each seed | median | over one pair's, median |")
    print("|---|---|---|---|---|")
    met = {"pairs": [], "free": []}
    for scen in scenarios:
        for fleet in fleets:
            times = [s.get((scen, fleet)) for s in seeds]
            pair = [s.get((scen, "1 pair")) for s in seeds]
            if any(t is None for t in times):
                continue
            each = " / ".join(f"{t / 60:.2f} min" if ok else "not reached" for t, ok in times)
            ratios = [t / p[0] for (t, _), p in zip(times, pair) if p is not None]
            med = statistics.median(t for t, _ in times)
            print(f"| {scen} | {fleet} | {each} | {med / 60:.2f} min | {statistics.median(ratios):.2f} |")
            if fleet.endswith("pairs"):
                met["pairs"].append((scen, statistics.median(ratios), med))
            elif fleet.startswith("free"):
                met["free"].append((scen, med))
    pairs = {s: m for s, _, m in met["pairs"]}
    print(f"\n- 4 pairs at most a third of one pair's time (median ratio over seeds): "
          f"{sum(r <= 1 / 3 for _, r, _ in met['pairs'])} of {len(met['pairs'])} scenarios")
    print(f"- the free swarm at least as fast as the 4 pairs (median times over seeds): "
          f"{sum(m <= pairs[s] for s, m in met['free'] if s in pairs)} of {len(met['free'])} scenarios")
    return 0


if __name__ == "__main__":
    sys.exit(main())
