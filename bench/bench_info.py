"""The default method's compute: whole missions, decisions, and the screen's decisions.

    python bench/bench_info.py                      # 3 runs of a 3-hour mission + agreement
    python bench/bench_info.py --hours 1 --repeats 3
    python bench/bench_info.py --only agreement
    python bench/bench_info.py --only basis         # the aggregation basis against exact

Each whole run is ``swarm sim configs/sim/info.yaml`` (one pair, M0-0 / centred) in a
fresh process, with timers around ``InfoPlanner.plan`` (one decision: a batch of
``strategy.n`` beams), ``InfoPlanner._pick`` (one beam of it), ``InfoPlanner._rebuild``
and ``SmoothReconstruction.solve``. The agreement check scores every candidate of a pick
exactly (``||Sigma a||^2 / (a^T Sigma a + sigma^2) / seconds``; with sweeps, the joint gain
of a staying rover's beam and its fan) and compares the pick the
screen made (probes, then exact ``a^T Sigma a`` on ``screen``, then exact gains on
``shortlist``) with the best of them all.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_core import machine  # noqa: E402


def _timed(cls, name: str, store: list) -> None:
    original = getattr(cls, name)

    def wrapper(*args, **kwargs):
        t = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            store.append(time.perf_counter() - t)

    setattr(cls, name, wrapper)


def one_run(hours: float) -> dict:
    """Child process: one mission with timers; prints its figures."""
    from sim.fastsim import FastSim
    from swarm.build import build
    from swarm.config import load_mission_config
    from swarm.estimate import SmoothReconstruction
    from swarm.plan.info import InfoPlanner

    timers = {k: [] for k in ("plan", "pick", "rebuild", "solve")}
    for cls, name, key in ((InfoPlanner, "plan", "plan"), (InfoPlanner, "_pick", "pick"),
                           (InfoPlanner, "_rebuild", "rebuild"), (SmoothReconstruction, "solve", "solve")):
        _timed(cls, name, timers[key])
    t0 = time.perf_counter()
    setup = build(load_mission_config(REPO / "configs/sim/info.yaml", [
        f"max_mission_time_s={hours * 3600}", "beams=100000"]))
    build_s = time.perf_counter() - t0
    summary = FastSim(setup).run()
    out = {"wall_s": time.perf_counter() - t0, "build_s": build_s, "beams": summary["beams"],
           "plume_error": summary["plume_error"], "t037": summary["time_to_error_s"]["0.37"],
           "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    for k, v in timers.items():
        v = [x for x in v if x > 0] or [0.0]
        out[k] = {"n": len(v), "p50_ms": 1e3 * float(np.percentile(v, 50)),
                  "p99_ms": 1e3 * float(np.percentile(v, 99)), "total_s": float(sum(v))}
    return out


def agreement(minutes: float, every: int) -> dict:
    """Screened picks against the exact best over all candidates (every ``every``-th pick)."""
    from sim.fastsim import FastSim
    from swarm.build import build
    from swarm.config import load_mission_config
    from swarm.plan.info import InfoPlanner

    setup = build(load_mission_config(REPO / "configs/sim/info.yaml", [
        f"max_mission_time_s={minutes * 60}", "beams=100000"]))
    picks, regrets = [0], []
    original = InfoPlanner._pick

    def checked(self, ugv_m, uav_m):
        picks[0] += 1
        if picks[0] % every:
            return original(self, ugv_m, uav_m)
        state = self._rng.bit_generator.state
        g_idx, a_idx, rows = self._candidates(ugv_m, uav_m)
        self._rng.bit_generator.state = state          # the real pick draws the same candidates
        secs = self._seconds(ugv_m, uav_m, g_idx, a_idx)
        fan = self._fan_rows(ugv_m, uav_m, g_idx, a_idx)
        exact = self._exact_scores(rows, g_idx, a_idx, np.arange(len(g_idx)), secs, fan)   # every candidate
        chosen = original(self, ugv_m, uav_m)
        best = float(exact.max())
        regrets.append(1.0 - chosen[0] / best if best > 0 else 0.0)
        return chosen

    InfoPlanner._pick = checked
    FastSim(setup).run()
    InfoPlanner._pick = original
    r = np.asarray(regrets)
    return {"checked": len(r), "same": float(np.mean(r < 1e-9)), "median_regret": float(np.median(r)),
            "p90_regret": float(np.percentile(r, 90)), "max_regret": float(r.max())}


def _forced_basis(fn):
    """Call ``fn()`` with the aggregation basis forced on a 1 m world (f = 2: 2 m cubes)."""
    import swarm.estimate as est

    limit = est.DENSE_MAX_STATE
    est.DENSE_MAX_STATE, est._PRIORS = 1500, {}
    try:
        return fn()
    finally:
        est.DENSE_MAX_STATE, est._PRIORS = limit, {}


def basis_agreement(minutes: float, every: int, length_m: float) -> dict:
    """The aggregation basis' picks against the exact planner's, on a 1 m world.

    A mission runs with the exact (dense) planner; at every ``every``-th decision two side
    planners, one exact and one with the basis forced (2 m cubes), rebuild their Sigma from
    the same beams, estimate and hyper-parameters, and pick from the same candidates. Each
    pick is scored by the exact Sigma over all candidates. With ``length_m`` = 8 the prior
    in voxel units, and its correlation length per cube, are the 0.5 m world's (``eps =
    (voxel / length)^2``; 1 m cubes there), which cannot be run exactly (8 GB a matrix)."""
    from sim.fastsim import FastSim
    from swarm.build import build, make_planner
    from swarm.config import load_mission_config
    from swarm.plan.info import InfoPlanner

    cfg = load_mission_config(REPO / "configs/sim/info.yaml", [
        f"max_mission_time_s={minutes * 60}", "beams=100000", f"reconstruction.length_m={length_m}"])
    setup = build(cfg)
    exact_side = make_planner(cfg, setup.world, setup.travel)
    basis_side = _forced_basis(lambda: make_planner(cfg, setup.world, setup.travel))
    assert basis_side.prior.basis is not None and exact_side.prior.basis is None
    calls, regrets, own = [0], [], []
    original = InfoPlanner.plan

    def checked(self, state, rng, limit):
        calls[0] += 1
        if calls[0] % every == 0 and state.recon.n_beams:
            ugv_m, uav_m = np.asarray(state.ugv_m, float), np.asarray(state.uav_m, float)
            exact_side._rebuild(state)
            basis_side._rebuild(state)
            rs = exact_side._rng.bit_generator.state
            g_idx, a_idx, rows = exact_side._candidates(ugv_m, uav_m)
            secs = exact_side._seconds(ugv_m, uav_m, g_idx, a_idx)
            fan = exact_side._fan_rows(ugv_m, uav_m, g_idx, a_idx)
            exact = exact_side._exact_scores(rows, g_idx, a_idx, np.arange(len(g_idx)), secs, fan)
            best = float(exact.max())
            for side, out in ((basis_side, regrets), (exact_side, own)):
                side._rng.bit_generator.state = rs     # the same candidates
                _, gi, ai, _ = side._pick(ugv_m, uav_m)
                k = int(np.flatnonzero((g_idx == gi) & (a_idx == ai))[0])
                out.append(1.0 - exact[k] / best if best > 0 else 0.0)
            exact_side._rng.bit_generator.state = rs
        return original(self, state, rng, limit)

    InfoPlanner.plan = checked
    try:
        FastSim(setup).run()
    finally:
        InfoPlanner.plan = original
    r, o = np.asarray(regrets), np.asarray(own)
    return {"checked": len(r), "cube": basis_side.prior.cube, "columns": basis_side.prior.basis.shape[1],
            "median_regret": float(np.median(r)), "p90_regret": float(np.percentile(r, 90)),
            "mean_regret": float(np.mean(r)), "exact_median_regret": float(np.median(o)),
            "exact_mean_regret": float(np.mean(o))}


def basis_missions(minutes: float, length_m: float, seeds: list[int]) -> list[dict]:
    """Whole missions with the exact planner and with the basis forced (planner, lambda and
    std alike), per seed: error at the end and time to 0.37."""
    from sim.fastsim import FastSim
    from swarm.build import build
    from swarm.config import load_mission_config

    out = []
    for seed in seeds:
        for forced in (False, True):
            cfg = load_mission_config(REPO / "configs/sim/info.yaml", [
                f"max_mission_time_s={minutes * 60}", "beams=100000", f"seed={seed}",
                f"reconstruction.length_m={length_m}"])
            run = lambda: FastSim(build(cfg)).run()  # noqa: E731
            s = _forced_basis(run) if forced else run()
            out.append({"seed": seed, "basis": forced, "error": s["plume_error"],
                        "t037": s["time_to_error_s"]["0.37"], "coverage": s["coverage_2std"]})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--hours", type=float, default=3.0, help="mission time of each run (default 3 h)")
    ap.add_argument("--only", choices=["runs", "agreement", "basis"], action="append")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(one_run(args.hours)))
        return 0
    only = args.only or ["runs", "agreement", "basis"]
    print(f"machine: {machine()}\n")
    if "runs" in only:
        runs = []
        for _ in range(args.repeats):
            p = subprocess.run([sys.executable, __file__, "--child", "--hours", str(args.hours)], cwd=REPO,
                               capture_output=True, text=True, check=True)
            runs.append(json.loads(p.stdout.strip().splitlines()[-1]))
            print(f"  run: {runs[-1]['wall_s']:.1f} s wall, {runs[-1]['beams']} beams", flush=True)
        med = lambda f: statistics.median(f(r) for r in runs)  # noqa: E731
        walls = ", ".join(f"{r['wall_s']:.1f}" for r in runs)
        print(f"\n{args.hours:g} h missions, median of {len(runs)}: wall {med(lambda r: r['wall_s']):.1f} s "
              f"(runs {walls}), build {med(lambda r: r['build_s']):.1f} s, "
              f"{runs[0]['beams']} beams, error {runs[0]['plume_error']:.3f}, peak RSS {med(lambda r: r['peak_rss_mib']):.0f} MiB")
        print("| step | count | p50 | p99 | total |")
        print("|---|---|---|---|---|")
        for k in ("plan", "pick", "rebuild", "solve"):
            print(f"| {k} | {runs[0][k]['n']} | {med(lambda r: r[k]['p50_ms']):.1f} ms | "
                  f"{med(lambda r: r[k]['p99_ms']):.1f} ms | {med(lambda r: r[k]['total_s']):.1f} s |")
    if "agreement" in only:
        a = agreement(20.0, 5)
        print(f"\nscreened picks against the exact best of all candidates ({a['checked']} picks of a "
              f"20-minute mission): same pick {100 * a['same']:.0f} %, regret median "
              f"{100 * a['median_regret']:.2f} %, p90 {100 * a['p90_regret']:.2f} %, max {100 * a['max_regret']:.1f} %")
    if "basis" in only:
        for length in (8.0, 4.0):
            a = basis_agreement(20.0, 4, length)
            print(f"\naggregation basis ({a['columns']} aggregates of {a['cube']}^3 voxels) against the exact "
                  f"planner, length_m {length:g}, {a['checked']} decisions of a 20-minute mission: regret "
                  f"median {100 * a['median_regret']:.2f} %, mean {100 * a['mean_regret']:.2f} %, p90 "
                  f"{100 * a['p90_regret']:.2f} % (the exact planner's own screen: median "
                  f"{100 * a['exact_median_regret']:.2f} %, mean {100 * a['exact_mean_regret']:.2f} %)", flush=True)
            rows = basis_missions(20.0, length, [1, 2, 3])
            for forced in (False, True):
                sel = [r for r in rows if r["basis"] == forced]
                errs = ", ".join(f"{r['error']:.3f}" for r in sel)
                t = ", ".join("-" if r["t037"] is None else f"{r['t037']:.0f}" for r in sel)
                cov = ", ".join(f"{r['coverage']:.3f}" for r in sel)
                print(f"  {'basis' if forced else 'exact'}: error at 20 min {errs}; to 0.37 {t} s; "
                      f"coverage {cov} (seeds 1-3)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
