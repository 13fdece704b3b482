"""Swarm scaling: simulated time to reach plume-error thresholds with N vehicles.

    python bench/scaling.py [--config configs/sim/random.yaml] [--n 1,2,4,8] [--seeds 1,2,3]

For every N: N fixed pairs, and a free swarm of N rovers and N drones, in M0-0/centred, on
the fast simulator (the mission core the runtime drives). Prints the median over seeds of
the mission time to reach plume error 0.5, 0.37 and 0.3, and the scaling efficiency
T(1) / (N T(N)) at 0.37 (T(1) from 1 pair for both modes; if the first N is not 1,
relative to that N's pairs: N0 T(N0) / (N T(N))). ``swarm scale`` is the same
experiment for one mode, with a plot.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sim.fastsim import FastSim  # noqa: E402
from swarm.study import scale  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/sim/random.yaml")
    ap.add_argument("--n", default="1,2,4,8")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--beams", type=int, default=3500)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="extra config overrides")
    args = ap.parse_args()
    ns = [int(x) for x in args.n.split(",")]
    seeds = [int(x) for x in args.seeds.split(",")]
    sets = [f"beams={args.beams}", "scenario.map=M0-0", "scenario.plume=centred", *args.set]
    extra = f", {' '.join(args.set)}" if args.set else ""
    print(f"{args.config}{extra}, M0-0/centred, {args.beams} beams max, seeds {seeds} (median), "
          f"kinematic time model\n")
    print("| mode | N | to 0.5 | to 0.37 | to 0.3 | efficiency at 0.37 | final error |")
    print("|---|---|---|---|---|---|---|")
    fmt = lambda x: "-" if x is None else f"{x / 3600:.2f} h"  # noqa: E731
    t1 = None  # N T(N) of the first N's pairs, T(1) when the first N is 1
    for mode in ("pairs", "free"):
        table = scale(REPO / args.config, ns, mode, seeds, lambda setup, n, seed: FastSim(setup).run(), sets)
        if t1 is None and table[0]["to_0.37_s"] is not None:
            t1 = table[0]["to_0.37_s"] * ns[0]
        for r in table:
            t = r["to_0.37_s"]
            eff = "-" if t is None or t1 is None else f"{t1 / (r['N'] * t):.2f}"
            print(f"| {mode} | {r['N']} | {fmt(r['to_0.5_s'])} | {fmt(t)} | {fmt(r['to_0.3_s'])} | {eff} | "
                  f"{r['plume_error']:.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
