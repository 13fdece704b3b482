"""Swarm scaling (issue 3): simulated time to reach plume-error thresholds with N vehicles.

    python bench/scaling.py [--config configs/sim/random.yaml] [--n 1,2,4,8] [--seeds 1,2,3]

For every N it runs the fast simulator (the same mission core as the runtime) with N fixed
pairs and with a free swarm of N rovers and N drones, in M0-0/centred, and reports the
median over seeds of the mission time to reach plume error 0.5, 0.37 and 0.3, and the
scaling efficiency T(1) / (N T(N)) at 0.37.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sim.fastsim import FastSim  # noqa: E402
from swarm.build import build  # noqa: E402
from swarm.config import load_sim_config  # noqa: E402


def run(config: str, n: int, mode: str, seed: int, beams: int) -> dict:
    cfg = load_sim_config(REPO / config, [f"beams={beams}", f"seed={seed}", f"swarm.mode={mode}",
                                          f"swarm.ugvs={n}", f"swarm.uavs={n}",
                                          "scenario.map=M0-0", "scenario.plume=centred"])
    return FastSim(build(cfg)).run()


def med(xs):
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/sim/random.yaml")
    ap.add_argument("--n", default="1,2,4,8")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--beams", type=int, default=3500)
    args = ap.parse_args()
    ns = [int(x) for x in args.n.split(",")]
    seeds = [int(x) for x in args.seeds.split(",")]
    print(f"{args.config}, M0-0/centred, {args.beams} beams max, seeds {seeds} (median), kinematic time model\n")
    print("| mode | N | to 0.5 | to 0.37 | to 0.3 | efficiency at 0.37 | final error |")
    print("|---|---|---|---|---|---|---|")
    base = None
    for mode in ("pairs", "free"):
        for n in ns:
            rs = [run(args.config, n, mode, s, args.beams) for s in seeds]
            t = {k: med([r["time_to_error_s"][k] for r in rs]) for k in ("0.5", "0.37", "0.3")}
            if mode == "pairs" and n == 1:
                base = t["0.37"]
            eff = "-" if base is None or t["0.37"] is None else f"{base / (n * t['0.37']):.2f}"
            fmt = lambda x: "-" if x is None else f"{x / 3600:.2f} h"  # noqa: E731
            print(f"| {mode} | {n} | {fmt(t['0.5'])} | {fmt(t['0.37'])} | {fmt(t['0.3'])} | {eff} | "
                  f"{med([r['plume_error'] for r in rs]):.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
