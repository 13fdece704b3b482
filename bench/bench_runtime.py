"""Runtime benchmarks. Prints Markdown tables for docs/benchmarks.md.

    python bench/bench_runtime.py [--repeats 3] [--only latency|decision|cpu|overhead]

* latency: one-way message latency from ``put`` to the consuming asyncio task, through
  ``swarm.bus`` (Zenoh callback -> Inbox -> event loop): in one process on one session, and
  between two processes through a router (clients on loopback).
* decision: the allocator's decision latency, i.e. ``Mission.on_measurement`` (record,
  re-solve, plan, allocate), timed inside fast-simulator runs of the mission configs.
* cpu: CPU use of ``swarm run`` (one process) with 1, 4, 16 and 32 pairs at speedup 20,
  over a fixed wall-clock window.
* overhead: how much longer a ``swarm run`` mission takes on the mission clock than the
  fast simulator's, for ``configs/missions/pair.yaml`` (60 beams) at several speedups, on
  an idle machine and with every core kept busy by a spinning process. The fast simulator
  spends no time on messages and computation; the runtime does, in wall time, which the
  speedup multiplies on the mission clock.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import multiprocessing
import os
import resource
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgpack
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.bench_core import machine  # noqa: E402

N_MSG = 2000
RATE_HZ = 200.0


async def _consume(bus, key, n, out):
    inbox = bus.subscribe(key)
    out["ready"] = True
    while len(out["lat"]) < n:
        for _, payload, _ in await inbox.batch():
            out["lat"].append(time.time_ns() - msgpack.unpackb(payload)["t"])
    inbox.subscriber.undeclare()


async def latency_in_process() -> list[float]:
    from swarm.bus import Bus, open_session, zenoh_config

    session = open_session(zenoh_config("peer"))
    bus = Bus(session, asyncio.get_running_loop())
    out = {"lat": [], "ready": False}
    consumer = asyncio.create_task(_consume(bus, "bench/lat", N_MSG, out))
    while not out["ready"]:
        await asyncio.sleep(0.01)
    pub = session.declare_publisher("bench/lat")
    for _ in range(N_MSG):
        pub.put(msgpack.packb({"t": time.time_ns(), "pad": b"x" * 100}))
        await asyncio.sleep(1 / RATE_HZ)
    await asyncio.wait_for(consumer, 10)
    session.close()
    return [x / 1e3 for x in out["lat"]]


def _child(endpoint: str, path: str) -> None:
    from swarm.bus import Bus, open_session, zenoh_config

    async def main():
        session = open_session(zenoh_config("client", connect=[endpoint]))
        bus = Bus(session, asyncio.get_running_loop())
        out = {"lat": [], "ready": False}
        task = asyncio.create_task(_consume(bus, "bench/lat", N_MSG, out))
        while not out["ready"]:
            await asyncio.sleep(0.01)
        session.put("bench/ready", b"1")
        await asyncio.wait_for(task, 60)
        Path(path).write_text(json.dumps(out["lat"]))
        session.close()

    asyncio.run(main())


def latency_multi_process() -> list[float]:
    from agents.launch import free_port
    from swarm.bus import open_session, zenoh_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(zenoh_config("router", listen=[endpoint]))
    pub_session = open_session(zenoh_config("client", connect=[endpoint]))
    ready = []
    sub = pub_session.declare_subscriber("bench/ready", lambda s: ready.append(1))
    with tempfile.TemporaryDirectory() as tmp:
        path = str(Path(tmp) / "lat.json")
        ctx = multiprocessing.get_context("spawn")
        p = ctx.Process(target=_child, args=(endpoint, path))
        p.start()
        t0 = time.time()
        while not ready and time.time() - t0 < 30:
            time.sleep(0.01)
        time.sleep(0.2)
        pub = pub_session.declare_publisher("bench/lat")
        for _ in range(N_MSG + 50):
            pub.put(msgpack.packb({"t": time.time_ns(), "pad": b"x" * 100}))
            time.sleep(1 / RATE_HZ)
        p.join(60)
        lat = json.loads(Path(path).read_text())
    sub.undeclare()
    pub_session.close()
    router.close()
    return [x / 1e3 for x in lat]


def decision(config: str, beams: int) -> list[float]:
    from sim.fastsim import FastSim
    from swarm.build import build
    from swarm.config import load_mission_config

    sim = FastSim(build(load_mission_config(REPO / config, [f"beams={beams}"])))
    times = []
    orig = sim.mission.on_measurement

    def timed(m):
        t = time.perf_counter()
        r = orig(m)
        times.append(time.perf_counter() - t)
        return r

    sim.mission.on_measurement = timed
    sim.run()
    return [t * 1e3 for t in times]


def cpu(pairs: int, window_s: float) -> dict:
    """CPU seconds per wall second of one `swarm run` process over ``window_s`` seconds."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        p = subprocess.Popen([sys.executable, "-m", "swarm.cli", "run", "configs/missions/pairs4.yaml",
                              "--set", f"swarm.ugvs={pairs}", "--set", f"swarm.uavs={pairs}",
                              "--set", "beams=100000", "--speedup", "20", "-q", "--out", str(out)],
                             cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        time.sleep(window_s)
        p.send_signal(signal.SIGINT)
        p.wait(60)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        summary = json.loads((out / "summary.json").read_text())
    used = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"cpu_pct": 100 * used / wall, "beams": summary["beams"], "wall_s": wall}


def _spin() -> None:
    while True:
        pass


def overhead(speedup: float, beams: int, busy: bool) -> dict:
    """One ``run_local`` of pair.yaml against the fast simulator: mission-time excess."""
    from agents.launch import run_local
    from sim.fastsim import FastSim
    from swarm.build import build
    from swarm.config import load_mission_config

    def setup():
        return build(load_mission_config(REPO / "configs/missions/pair.yaml", [f"beams={beams}"]))

    fast = FastSim(setup()).run()["mission_time_s"]
    spinners = [multiprocessing.Process(target=_spin, daemon=True) for _ in range(os.cpu_count() if busy else 0)]
    for p in spinners:
        p.start()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            run = asyncio.run(run_local(setup(), Path(tmp) / "run", speedup=speedup))["mission_time_s"]
    finally:
        for p in spinners:
            p.kill()
            p.join()
    return {"fast_s": fast, "run_s": run, "excess": run / fast - 1,
            "wall_ms_per_beam": 1e3 * (run - fast) / beams / speedup}


def pct(xs, q):
    return float(np.percentile(xs, q))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", action="append", choices=["latency", "decision", "cpu", "overhead"])
    ap.add_argument("--window", type=float, default=15.0, help="seconds per CPU measurement")
    args = ap.parse_args()
    only = args.only or ["latency", "decision", "cpu", "overhead"]
    print(f"machine: {machine()}\nrepeats: {args.repeats}\n")
    if "latency" in only:
        print(f"| message latency ({N_MSG} msgs at {RATE_HZ:.0f} Hz, put -> asyncio task) | p50 | p99 | runs (p50) |")
        print("|---|---|---|---|")
        for name, fn in (("one process, one session", lambda: asyncio.run(latency_in_process())),
                         ("two processes, clients of a router", latency_multi_process)):
            runs = [fn() for _ in range(args.repeats)]
            p50s = [pct(r, 50) for r in runs]
            p99s = [pct(r, 99) for r in runs]
            print(f"| {name} | {statistics.median(p50s):.0f} us | {statistics.median(p99s):.0f} us | "
                  f"{', '.join(f'{x:.0f}' for x in p50s)} |", flush=True)
        print()
    if "decision" in only:
        print("| allocator decision (Mission.on_measurement) | decisions | p50 | p99 | max |")
        print("|---|---|---|---|---|")
        for config, beams in (("configs/missions/pair.yaml", 600), ("configs/missions/pairs4.yaml", 600),
                              ("configs/missions/free_3x5.yaml", 600), ("configs/sim/best_beam.yaml", 600)):
            ts = decision(config, beams)
            print(f"| `{config}`, {beams} beams | {len(ts)} | {pct(ts, 50):.2f} ms | {pct(ts, 99):.1f} ms | "
                  f"{max(ts):.1f} ms |", flush=True)
        print()
    if "cpu" in only:
        print(f"| `swarm run`, one process, speedup 20 | agents | CPU (median) | runs | beams in {args.window:.0f} s |")
        print("|---|---|---|---|---|")
        for pairs in (1, 4, 16, 32):
            runs = [cpu(pairs, args.window) for _ in range(args.repeats)]
            c = [r["cpu_pct"] for r in runs]
            print(f"| {pairs} pairs | {1 + 3 * pairs} | {statistics.median(c):.0f} % of one core | "
                  f"{', '.join(f'{x:.0f}' for x in c)} % | {statistics.median(r['beams'] for r in runs):.0f} |",
                  flush=True)
        print()
    if "overhead" in only:
        logging.disable(logging.INFO)  # the agents' progress lines
        print("| `swarm run` against `swarm sim`, pair.yaml, 60 beams | speedup | fast sim | swarm run (median) | "
              "excess (runs) | wall per beam |")
        print("|---|---|---|---|---|---|")
        for busy in (False, True):
            for speedup in (5.0, 20.0, 50.0):
                runs = sorted((overhead(speedup, 60, busy) for _ in range(args.repeats)), key=lambda r: r["run_s"])
                mid = runs[len(runs) // 2]
                excess = ", ".join(f"{100 * r['excess']:+.1f}" for r in runs)
                print(f"| {'every core busy' if busy else 'idle machine'} | {speedup:.0f} | {mid['fast_s']:.1f} s | "
                      f"{mid['run_s']:.1f} s | {excess} % | "
                      f"{mid['wall_ms_per_beam']:.1f} ms |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
