"""``swarm``: the command line (the composition root of the project)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from swarm.errors import InputError

EXIT_INPUT = 2


def _cmd_sim(args) -> int:
    from sim.fastsim import FastSim
    from swarm.build import build
    from swarm.config import dump, load_sim_config
    from swarm.runlog import RunFolder, default_run_dir

    cfg = load_sim_config(Path(args.config), args.set or [])
    setup = build(cfg)
    out = Path(args.out) if args.out else default_run_dir(cfg.name)
    run = RunFolder(out, dump(cfg))
    run.log.info("swarm sim %s -> %s", args.config, out)
    run.log.info("world %s voxels, %d state voxels; strategy %s; %d beams", setup.world.shape,
                 setup.world.n_state, cfg.strategy.kind, cfg.beams)
    with _progress(cfg.beams, quiet=args.quiet, log=run.log) as on_progress:
        sim = FastSim(setup, on_beam=run.beam, on_progress=on_progress, log=run.log)
        with _stop_on_sigint(sim.request_stop):
            summary = sim.run()
    run.finish(summary)
    print(f"run folder: {out}")
    print(f"plume error: {summary['plume_error']:.4f} after {summary['beams']} beams; "
          f"mission time {summary['mission_time_s']:.0f} s; wall {summary['wall_time_s']:.1f} s")
    if summary["interrupted"]:
        print("interrupted: the run folder holds the beams measured so far", file=sys.stderr)
        return 130
    return 0


class _stop_on_sigint:
    """First Ctrl-C: finish the current event, then stop cleanly. Second: abort."""

    def __init__(self, request_stop):
        self.request_stop = request_stop

    def __enter__(self):
        import signal

        def handler(signum, frame):
            signal.signal(signal.SIGINT, signal.default_int_handler)
            self.request_stop()

        self._old = signal.signal(signal.SIGINT, handler)
        return self

    def __exit__(self, *exc):
        import signal

        signal.signal(signal.SIGINT, self._old)
        return False


class _progress:
    """Progress of a run: a rich bar on stderr when it is a terminal, else a line every 10 %
    (and into ``log`` if given). Yields ``callback(beam, target, plume_error, time_s)``."""

    def __init__(self, total: int, quiet: bool, log=None):
        self.total, self.quiet, self.log = total, quiet, log
        self.bar = not quiet and sys.stderr.isatty()

    def __enter__(self):
        update = None
        if self.bar:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._p = Progress(TextColumn("beams"), BarColumn(), MofNCompleteColumn(),
                               TextColumn("plume error {task.fields[err]:.3f}"),
                               TextColumn("mission {task.fields[t]:.0f} s"), TimeElapsedColumn(),
                               console=Console(stderr=True), transient=True)
            self._p.start()
            task = self._p.add_task("run", total=self.total, err=1.0, t=0.0)
            update = lambda beam, err, t: self._p.update(task, completed=beam, err=err, t=t)  # noqa: E731

        def callback(beam, target, err, t_s):
            if update:
                update(beam, err, t_s)
            if beam % max(1, target // 10) == 0:
                line = f"beam {beam}/{target}  plume error {err:.4f}  mission time {t_s:.0f} s"
                if self.log:
                    self.log.info(line)
                if not self.quiet and not self.bar:
                    print(line, file=sys.stderr, flush=True)
        return callback

    def __exit__(self, *exc):
        if self.bar:
            self._p.stop()
        return False


def _cmd_run(args) -> int:
    import asyncio

    from agents.launch import run_local, run_processes
    from swarm.build import build
    from swarm.config import load_sim_config
    from swarm.runlog import default_run_dir

    cfg = load_sim_config(Path(args.config), args.set or [])
    if args.speedup is not None and args.speedup <= 0:
        raise InputError(f"--speedup {args.speedup}: expected a number > 0")
    setup = build(cfg)
    out = Path(args.out) if args.out else default_run_dir(cfg.name)
    speedup = args.speedup or cfg.runtime.speedup
    n = 1 + len(setup.ugvs) * 2 + len(setup.uavs)
    where = f"{n} processes and a router" if args.processes else "one process on one embedded Zenoh session"
    print(f"swarm run: {len(setup.ugvs)} rovers, {len(setup.uavs)} drones ({cfg.swarm.mode}), "
          f"{n} agents in {where}, speedup {speedup:g}", file=sys.stderr)
    if args.processes:
        summary = run_processes(setup, out, speedup)
    else:
        with _progress(cfg.beams, quiet=args.quiet) as on_progress:
            summary = asyncio.run(run_local(setup, out, speedup, on_progress))
    print(f"run folder: {out}")
    print(f"plume error: {summary.get('plume_error', float('nan')):.4f} after {summary.get('beams', 0)} beams; "
          f"mission time {summary.get('mission_time_s', 0):.0f} s; wall {summary.get('wall_time_s', 0):.1f} s")
    if summary.get("interrupted"):
        print("interrupted: the run folder holds the beams measured so far", file=sys.stderr)
        return 130
    return 0


def _cmd_agent(args) -> int:
    import asyncio

    from agents.launch import run_agent
    from swarm.bus import config_from_args
    from swarm.config import load_sim_config
    from swarm.runlog import default_run_dir

    cfg = load_sim_config(Path(args.config), args.set or [])
    conf = config_from_args(args, default_mode="client" if args.connect else "peer")
    out = Path(args.out) if args.out else (default_run_dir(cfg.name) if args.role == "allocator" else None)
    code = asyncio.run(run_agent(args.role, args.id, cfg, conf, out, args.speedup))
    if args.role == "allocator":
        print(f"run folder: {out}")
    return code


def _cmd_router(args) -> int:
    import time

    from swarm.bus import config_from_args, open_session

    if not args.listen:
        args.listen = ["tcp/127.0.0.1:7447"]
    session = open_session(config_from_args(args, default_mode="router"))
    print(f"zenoh router listening on {', '.join(args.listen)} (Ctrl-C stops)", file=sys.stderr)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        return 0
    finally:
        session.close()


def _cmd_scenarios(args) -> int:
    from swarm.config import MAPS, PLUMES, SCENARIO_DIR

    if args.action == "generate":
        from sim.scenarios import generate

        out = Path(args.dir) if args.dir else SCENARIO_DIR
        for path in generate(out):
            print(path)
        return 0
    base = Path(args.dir) if args.dir else SCENARIO_DIR
    print(f"{'scenario':<24} {'map':<6} {'plume':<15} files")
    for m in MAPS:
        for p in PLUMES:
            ok = (base / "maps" / f"{m}.png").exists() and (base / "plumes" / f"{p}.npy").exists()
            print(f"{m + '/' + p:<24} {m:<6} {p:<15} {'ok' if ok else 'missing (run: swarm scenarios generate)'}")
    return 0


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="swarm",
        description="plume-swarm: 3-D gas-plume tomography with rovers (TDLAS) and drones "
                    "(retro-reflector). See README.md and docs/.")
    ap.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sim = sub.add_parser("sim", help="run one mission in the fast simulator",
                         description="Run one mission in the fast discrete-event simulator and "
                                     "write a run folder (config.yaml, messages.log, beams.csv, "
                                     "summary.json).")
    sim.add_argument("config", help="sim config YAML, e.g. configs/sim/hourglass_9_4_4.yaml")
    sim.add_argument("--set", action="append", metavar="KEY=VALUE",
                     help="override a config key (dotted), e.g. --set beams=500 "
                          "--set scenario.map=M1-1; repeatable")
    sim.add_argument("--out", metavar="DIR", help="run folder (default runs/<time>-<name>)")
    sim.add_argument("-q", "--quiet", action="store_true", help="no progress display")
    sim.set_defaults(func=_cmd_sim)

    from swarm.bus import add_zenoh_flags

    run = sub.add_parser("run", help="run a mission on the Zenoh runtime (every agent, locally)",
                         description="Start every agent the config names on this machine: by "
                                     "default in this process on one embedded Zenoh session; with "
                                     "--processes each agent in its own process, as a client of a "
                                     "router this command starts. Writes the same run folder as "
                                     "swarm sim, plus agents/<id>.log.")
    run.add_argument("config", help="mission config YAML, e.g. configs/missions/pair.yaml")
    run.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key")
    run.add_argument("--out", metavar="DIR", help="run folder (default runs/<time>-<name>)")
    run.add_argument("--speedup", type=float, help="mission clock / real time (default runtime.speedup, 20)")
    run.add_argument("--processes", action="store_true", help="one OS process per agent, with a router")
    run.add_argument("-q", "--quiet", action="store_true", help="no progress display")
    run.set_defaults(func=_cmd_run)

    ag = sub.add_parser("agent", help="run one agent (as on an onboard computer)",
                        description="Run a single agent of a mission until the allocator stops "
                                    "the mission. Without --connect it is a Zenoh peer; with "
                                    "-e ENDPOINT a client of that router.")
    ag.add_argument("role", choices=("ugv", "uav", "sensor", "allocator"))
    ag.add_argument("--id", required=True, help="agent id, e.g. ugv0, uav1, tdlas_ugv0, allocator")
    ag.add_argument("config", help="mission config YAML")
    ag.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key")
    ag.add_argument("--out", metavar="DIR", help="run folder (allocator) or log folder")
    ag.add_argument("--speedup", type=float, help="allocator: mission clock / real time")
    add_zenoh_flags(ag)
    ag.set_defaults(func=_cmd_agent)

    ro = sub.add_parser("router", help="run a Zenoh router (a Python session in router mode)",
                        description="A Zenoh router for agents in client mode. Default listen "
                                    "endpoint tcp/127.0.0.1:7447.")
    add_zenoh_flags(ro)
    ro.set_defaults(func=_cmd_router)

    sc = sub.add_parser("scenarios", help="generate or list the thesis scenarios",
                        description="The 5 thesis maps x 5 plumes. 'generate' writes the maps "
                                    "(PNG) and plumes (.npy); 'list' shows the 25 combinations.")
    sc.add_argument("action", choices=("generate", "list"))
    sc.add_argument("--dir", help="scenario folder (default configs/scenarios)")
    sc.set_defaults(func=_cmd_scenarios)
    return ap


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("plume-swarm")
    except PackageNotFoundError:
        return "unknown"


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except InputError as exc:
        print(f"swarm: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("swarm: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
