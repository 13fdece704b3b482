"""Core benchmarks, each against its target. Prints a Markdown table for docs/benchmarks.md.

    python bench/bench_core.py            # all, 3 repeats each
    python bench/bench_core.py --repeats 5 --only hourglass

Each whole-run figure is the median of ``--repeats`` runs of ``swarm sim`` in a fresh
process (so peak RSS is that process's own); the decision latency is the median over many
decisions in one process.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

RUNS = {
    "hourglass": ("configs/sim/hourglass_9_4_4.yaml", ["beams=6000"], 10.0),
    "best_beam": ("configs/sim/best_beam.yaml", ["beams=6000"], 180.0),
}


def one_run(config: str, overrides: list[str]) -> dict:
    """Child process: one swarm sim run; prints its summary plus peak RSS."""
    from swarm.cli import main

    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        args = ["sim", config, "-q", "--out", str(Path(tmp) / "run")]
        for o in overrides:
            args += ["--set", o]
        import contextlib
        import io

        with contextlib.redirect_stdout(io.StringIO()):
            assert main(args) == 0
        wall = time.perf_counter() - t
        summary = json.loads((Path(tmp) / "run" / "summary.json").read_text())
    summary["process_wall_s"] = wall
    summary["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return summary


def bench_run(name: str, repeats: int) -> dict:
    config, overrides, target = RUNS[name]
    results = []
    for _ in range(repeats):
        p = subprocess.run([sys.executable, __file__, "--child", name], cwd=REPO,
                           capture_output=True, text=True, check=True)
        results.append(json.loads(p.stdout.strip().splitlines()[-1]))
    walls = [r["process_wall_s"] for r in results]
    return {"name": name, "config": f"{config} --set {' '.join(overrides)}", "target_s": target,
            "wall_s": statistics.median(walls), "wall_all": walls,
            "peak_rss_mib": statistics.median(r["peak_rss_mib"] for r in results),
            "plume_error": results[0]["plume_error"], "beams": results[0]["beams"],
            "mission_time_s": results[0]["mission_time_s"]}


def bench_decision(repeats: int) -> dict:
    from swarm.build import build
    from swarm.config import load_mission_config
    from swarm.plan.strategies import PlanState

    setup = build(load_mission_config(REPO / "configs/sim/best_beam.yaml"))
    planner = setup.planners[None]
    n = setup.world.n_state
    rng = np.random.default_rng(0)
    times = []
    for _ in range(max(repeats, 3) * 20):
        state = PlanState(rng.random(n), rng.integers(0, 50, n).astype(float),
                          np.array([rng.integers(1, 19) + 0.5, rng.integers(1, 19) + 0.5, 0.5]),
                          np.array([10.5, 10.5, 9.5]))
        t = time.perf_counter()
        planner.plan(state, rng, 1)
        times.append(time.perf_counter() - t)
    return {"name": "best_beam_decision", "candidates": planner.candidates.n_groups,
            "nnz": planner.candidates.incidence.nnz, "target_ms": 50.0,
            "median_ms": 1e3 * statistics.median(times), "p95_ms": 1e3 * float(np.percentile(times, 95)),
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", choices=["hourglass", "best_beam", "decision"], action="append")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        config, overrides, _ = RUNS[args.child]
        print(json.dumps(one_run(config, overrides)))
        return 0
    only = args.only or ["hourglass", "decision", "best_beam"]
    print(f"machine: {machine()}")
    print(f"repeats: {args.repeats}\n")
    print("| benchmark | median | runs | target | peak RSS | result |")
    print("|---|---|---|---|---|---|")
    for name in only:
        if name == "decision":
            r = bench_decision(args.repeats)
            print(f"| best-beam decision ({r['candidates']} candidates, {r['nnz']} nnz) | "
                  f"{r['median_ms']:.1f} ms (p95 {r['p95_ms']:.1f}) | {max(args.repeats, 3) * 20} | "
                  f"<= {r['target_ms']:.0f} ms | {r['peak_rss_mib']:.0f} MiB | |", flush=True)
        else:
            r = bench_run(name, args.repeats)
            runs = ", ".join(f"{w:.1f}" for w in r["wall_all"])
            print(f"| `swarm sim {r['config']}` | {r['wall_s']:.1f} s | {runs} s | <= {r['target_s']:.0f} s | "
                  f"{r['peak_rss_mib']:.0f} MiB | {r['beams']} beams, plume error {r['plume_error']:.3f}, "
                  f"mission {r['mission_time_s'] / 3600:.1f} h |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
