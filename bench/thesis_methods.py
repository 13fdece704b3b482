"""Every thesis method on one scenario, plus the heuristic's sensitivity to c.

    python bench/thesis_methods.py [--beams 6000] [--map M0-0] [--plume centred]

Prints a Markdown table (figures for docs/results.md). Pattern and best-beam runs are
deterministic (no random choice and no sensor noise by default), so one run each suffices;
the random reference is the median of 3 seeds.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sim.fastsim import FastSim
from swarm.build import build
from swarm.config import load_mission_config

REPO = Path(__file__).resolve().parents[1]
METHODS = ["random", "hourglass_9_4_4", "cross_9_4_4", "inverted_pyramid_9_8_8", "pyramid_9_8_8",
           "cube_9_8_8", "best_beam", "n_best"]


def run(name: str, overrides: list[str]) -> dict:
    cfg = load_mission_config(REPO / "configs" / "sim" / f"{name}.yaml", overrides)
    return FastSim(build(cfg)).run()


def fmt_t(t):
    return "-" if t is None else f"{t / 3600:.2f} h"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--beams", type=int, default=6000)
    ap.add_argument("--map", default="M0-0")
    ap.add_argument("--plume", default="centred")
    ap.add_argument("--c", type=float, nargs="*", default=[3000, 300, 30, 3])
    args = ap.parse_args()
    base = [f"beams={args.beams}", f"scenario.map={args.map}", f"scenario.plume={args.plume}"]
    print(f"scenario {args.map}/{args.plume}, {args.beams} beams, kinematic time model\n")
    print("| method | c | plume error | to 0.5 | to 0.37 | to 0.3 | mission time | UGV km | UAV km | swaps | wall |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in METHODS:
        for c in (args.c if name in ("hourglass_9_4_4", "best_beam") else [3000]):
            if name == "random":
                rs = [run(name, base + [f"seed={s}"]) for s in (1, 2, 3)]
                r = sorted(rs, key=lambda x: x["plume_error"])[1]
                c_label = "-"
            else:
                r = run(name, base + [f"cost.c={c}"])
                c_label = f"{c:g}"
            t = r["time_to_error_s"]
            print(f"| {name} | {c_label} | {r['plume_error']:.3f} | {fmt_t(t['0.5'])} | {fmt_t(t['0.37'])} | "
                  f"{fmt_t(t['0.3'])} | {r['mission_time_s'] / 3600:.1f} h | {r['ugv_distance_m'] / 1000:.2f} | "
                  f"{r['uav_distance_m'] / 1000:.2f} | {r['battery_swaps']} | {r['wall_time_s']:.0f} s |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
