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
    with _progress(cfg.beams, quiet=args.quiet) as update:
        def on_progress(beam, target, err, t_s):
            update(beam, err, t_s)
            if beam % max(1, target // 10) == 0:
                line = f"beam {beam}/{target}  plume error {err:.4f}  mission time {t_s:.0f} s"
                run.log.info(line)
                if not args.quiet and not sys.stderr.isatty():
                    print(line, file=sys.stderr, flush=True)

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
    """A rich progress bar on stderr when it is a terminal (else a line every 10 %)."""

    def __init__(self, total: int, quiet: bool):
        self.total, self.enabled = total, not quiet and sys.stderr.isatty()

    def __enter__(self):
        if not self.enabled:
            return lambda *a: None
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self._p = Progress(TextColumn("beams"), BarColumn(), MofNCompleteColumn(),
                           TextColumn("plume error {task.fields[err]:.3f}"),
                           TextColumn("mission {task.fields[t]:.0f} s"), TimeElapsedColumn(),
                           console=Console(stderr=True), transient=True)
        self._p.start()
        task = self._p.add_task("sim", total=self.total, err=1.0, t=0.0)
        return lambda beam, err, t: self._p.update(task, completed=beam, err=err, t=t)

    def __exit__(self, *exc):
        if self.enabled:
            self._p.stop()
        return False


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
