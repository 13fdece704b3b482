"""``swarm``: the command line, and the composition root of the project.

This is the one module of ``swarm/`` that imports ``agents/`` and ``sim/`` (the rule is in
docs/architecture.md and tests/test_imports.py): here a built :class:`swarm.build.Setup`
meets what drives it, the fast simulator (:func:`fast_sim`) or the agents of the runtime.
Studies and ``swarm scale`` are handed these drivers rather than importing them. Plots and
tables are written by ``swarm.report``; this module parses, wires and prints.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
from pathlib import Path

from swarm.errors import InputError

EXIT_INPUT = 2


def fast_sim(setup, run=None, on_progress=None, interruptible: bool = False, truth=None) -> dict:
    """One mission of ``setup`` on the fast simulator; returns its summary.

    With ``run`` (a :class:`swarm.runlog.RunFolder`) the beams, the recording, the estimate
    and the summary go into the run folder. ``interruptible``: the first Ctrl-C ends the
    mission after the current event (``"interrupted": true``). ``truth``: the plume, if
    already loaded."""
    from sim.fastsim import FastSim
    from swarm.build import load_truth

    if truth is None:
        truth = load_truth(setup, need="swarm sim")
    if run is not None:
        run.record(setup.world, truth, setup.cfg.name)
    sim = FastSim(setup, on_progress=on_progress, log=None if run is None else run.log, run=run, truth=truth)
    with _stop_on_sigint(sim.request_stop) if interruptible else contextlib.nullcontext():
        summary = sim.run()
    if run is not None:
        run.finish(summary)
    return summary


def _cmd_sim(args) -> int:
    from swarm.build import build, load_truth
    from swarm.config import dump, load_mission_config
    from swarm.runlog import RunFolder, csv_columns, default_run_dir

    cfg = load_mission_config(Path(args.config), args.set or [])
    setup = build(cfg)
    truth = load_truth(setup, need="swarm sim")  # checked before the run folder exists
    out = Path(args.out) if args.out else default_run_dir(cfg.name)
    run = RunFolder(out, dump(cfg), columns=csv_columns(cfg))
    run.log.info("swarm sim %s -> %s", args.config, out)
    run.log.info("world %s voxels, %d state voxels; strategy %s; %d beams", setup.world.shape,
                 setup.world.n_state, cfg.strategy.kind, cfg.beams)
    if cfg.reconstruction.method == "smooth":
        from swarm.estimate import DENSE_MAX_STATE, smooth_prior

        prior = smooth_prior(setup.world, cfg.reconstruction.length_m)
        if prior.basis is not None:
            run.log.info("more than %d state voxels: covariances in %d aggregates of %d^3 voxels "
                         "(docs/architecture.md, fine voxels)", DENSE_MAX_STATE, prior.basis.shape[1], prior.cube)
    with _progress(quiet=args.quiet, log=run.log, budget_s=cfg.max_mission_time_s) as on_progress:
        summary = fast_sim(setup, run, on_progress, interruptible=True, truth=truth)
    _print_summary(out, summary)
    if summary["interrupted"]:
        print("interrupted: the run folder holds the beams measured so far", file=sys.stderr)
        return 130
    return 0


def _print_summary(out: Path, s: dict) -> None:
    """The one-screen end of a run: where it is and what it reached."""
    def t(x):
        return "not reached" if x is None else f"{x:.0f} s ({x / 3600:.2f} h)"

    print(f"run folder: {out}")
    err = s.get("plume_error", float("nan"))
    err = "not known (no plume: the truth is not known in the field)" if err is None else f"{err:.4f}"
    print(f"plume error: {err} after {s.get('beams', 0)} beams; "
          f"mission time {s.get('mission_time_s', 0):.0f} s; wall {s.get('wall_time_s', 0):.1f} s")
    tte = s.get("time_to_error_s") or {}
    if tte:
        print("time to plume error " + "; ".join(f"{k}: {t(v)}" for k, v in tte.items()))
    if "ugv_distance_m" in s:
        extra = f"; battery swaps {s['battery_swaps']}" if "battery_swaps" in s else ""
        print(f"distance: rovers {s['ugv_distance_m']:.0f} m, drones {s['uav_distance_m']:.0f} m{extra}; "
              f"failed beams {s.get('failed_beams', 0)}")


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
    (and into ``log`` if given). Yields ``callback(beam, target, plume_error, time_s)``.

    The progress is the larger of the beams' share of the callback's ``target`` and the
    mission time's share of ``budget_s`` (``max_mission_time_s``): the default configs cap the beams far above
    what their hour of mission time measures."""

    def __init__(self, quiet: bool, log=None, budget_s: float | None = None):
        self.quiet, self.log, self.budget_s = quiet, log, budget_s
        self.bar = not quiet and sys.stderr.isatty()
        self._step = 0

    def fraction(self, beam: int, target: int, t_s: float) -> float:
        """How far the run is, 0-1: beams of ``target`` or mission time of the budget."""
        frac = beam / max(target, 1)
        if self.budget_s:
            frac = max(frac, t_s / self.budget_s)
        return min(frac, 1.0)

    def __enter__(self):
        update = None
        if self.bar:
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn

            self._p = Progress(TextColumn("beam {task.fields[beam]}"), BarColumn(), TaskProgressColumn(),
                               TextColumn("plume error {task.fields[err]:.3f}"),
                               TextColumn("mission {task.fields[t]:.0f} s"), TimeElapsedColumn(),
                               console=Console(stderr=True), transient=True)
            self._p.start()
            task = self._p.add_task("run", total=1.0, beam=0, err=1.0, t=0.0)
            update = lambda beam, frac, err, t: self._p.update(task, completed=frac, beam=beam, err=err, t=t)  # noqa: E731

        def callback(beam, target, err, t_s):
            frac = self.fraction(beam, target, t_s)
            if update:
                update(beam, frac, err, t_s)
            step = int(frac * 10 + 1e-9)
            if step > self._step:
                self._step = step
                budget = f"/{self.budget_s:.0f}" if self.budget_s else ""
                line = f"beam {beam}/{target}  plume error {err:.4f}  mission time {t_s:.0f}{budget} s"
                if self.log:
                    self.log.info(line)
                if not self.quiet and not self.bar:
                    print(line, file=sys.stderr, flush=True)
        return callback

    def __exit__(self, *exc):
        if self.bar:
            self._p.stop()
        return False


def _count(n: int, noun: str) -> str:
    """``1 rover``, ``2 rovers``."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _cmd_run(args) -> int:
    import asyncio

    from agents.launch import run_local, run_processes
    from swarm.build import build
    from swarm.config import load_mission_config
    from swarm.runlog import default_run_dir

    cfg = load_mission_config(Path(args.config), args.set or [])
    if args.speedup is not None and args.speedup <= 0:
        raise InputError(f"--speedup {args.speedup}: expected a number > 0")
    setup = build(cfg)
    out = Path(args.out) if args.out else default_run_dir(cfg.name)
    speedup = args.speedup or cfg.runtime.speedup
    view_url = None
    args.processes = args.processes or args.secure
    if args.view or args.view_url:
        from swarm.recording import DEFAULT_VIEWER_URL, ensure_viewer

        if args.processes:
            raise InputError("--view: live view is for the one-process mode (drop --processes)")
        view_url = ensure_viewer(args.view_url or DEFAULT_VIEWER_URL)
    n = 1 + len(setup.ugvs) * 2 + len(setup.uavs)
    where = f"{n} processes and a router" if args.processes else "one process on one embedded Zenoh session"
    if args.secure:
        where += " (mutual TLS, access control; certificates in the run folder's certs/)"
    print(f"swarm run: {_count(len(setup.ugvs), 'rover')}, {_count(len(setup.uavs), 'drone')} ({cfg.swarm.mode}), "
          f"{n} agents in {where}, speedup {speedup:g}", file=sys.stderr)
    if args.processes:
        summary = run_processes(setup, out, speedup, secure=args.secure)
    else:
        with _progress(quiet=args.quiet, budget_s=cfg.max_mission_time_s) as on_progress:
            summary = asyncio.run(run_local(setup, out, speedup, on_progress, view_url=view_url))
    _print_summary(out, summary)
    if summary.get("interrupted"):
        print("interrupted: the run folder holds the beams measured so far", file=sys.stderr)
        return 130
    return 0


def _cmd_agent(args) -> int:
    import asyncio

    from agents.launch import run_agent
    from swarm.bus import config_from_args
    from swarm.config import load_mission_config
    from swarm.runlog import default_run_dir

    cfg = load_mission_config(Path(args.config), args.set or [])
    conf = config_from_args(args, default_mode="client" if args.connect else "peer")
    out = Path(args.out) if args.out else (default_run_dir(cfg.name) if args.role == "allocator" else None)
    if args.mavlink and (args.role not in ("ugv", "uav") or cfg.runtime.driver != "mavlink"):
        raise InputError("--mavlink: only for a ugv or uav agent of a config with runtime.driver: mavlink")
    if args.mavlink:
        from agents.drivers.mavlink import parse_link

        parse_link(args.mavlink)
    if args.tdlas and (args.role != "sensor" or cfg.runtime.sensor != "device"):
        raise InputError("--tdlas: only for a sensor agent of a config with runtime.sensor: device")
    if args.role == "sensor" and cfg.runtime.sensor == "device":
        from agents.drivers.tdlas import parse_link as tdlas_link

        tdlas_link(args.tdlas or cfg.runtime.tdlas_link)
    code = asyncio.run(run_agent(args.role, args.id, cfg, conf, out, args.speedup, mavlink=args.mavlink,
                                 echo=True, tdlas_link=args.tdlas))
    if args.role == "allocator":
        print(f"run folder: {out}")
    return code


def _cmd_router(args) -> int:
    import time

    from swarm.bus import config_from_args, open_session

    if not args.listen and not args.zenoh_config:
        args.listen = ["tcp/127.0.0.1:7447"]
    conf = config_from_args(args, default_mode="router")
    session = open_session(conf)
    where = ", ".join(args.listen) or conf.get_json("listen/endpoints")
    print(f"zenoh router listening on {where} (Ctrl-C stops)", file=sys.stderr)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        return 0
    finally:
        session.close()


def _cmd_view(args) -> int:
    import os

    from swarm.recording import NO_DISPLAY, has_display, viewer_command

    rrd = Path(args.run) / "recording.rrd" if Path(args.run).is_dir() else Path(args.run)
    if not rrd.exists():
        raise InputError(f"{args.run}: no recording.rrd (expected a run folder of swarm sim or swarm run)")
    if not args.web and not has_display():
        raise InputError(f"{NO_DISPLAY}; serve the web viewer instead: swarm view {args.run} --web")
    cmd = viewer_command(rrd, web=args.web)
    print(" ".join(cmd), file=sys.stderr)
    os.execv(cmd[0], cmd)
    return 0


def _cmd_report(args) -> int:
    import time

    from swarm.report import load_run, plot_comparison, plot_run

    runs = [load_run(Path(d)) for d in args.runs]
    for run in runs:
        for path in plot_run(run):
            print(path)
    if len(runs) > 1:
        out = Path(args.out) if args.out else Path("runs") / f"comparison-{time.strftime('%Y%m%d-%H%M%S')}"
        for path in plot_comparison(runs, out):
            print(path)
    return 0


def _count_progress(label: str, quiet: bool):
    """A rich bar for 'done of total' counts on a terminal, else a line per step with the
    time so far and, once a step is done here, the time left at this pace."""
    import time

    state = {"t0": time.monotonic(), "skipped": 0}

    def update(done, total, skipped=0):
        if quiet:
            return
        state["skipped"] = max(state["skipped"], skipped)
        if sys.stderr.isatty():
            if "p" not in state:
                from rich.console import Console
                from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

                state["p"] = Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                                      console=Console(stderr=True), transient=True)
                state["p"].start()
                state["t"] = state["p"].add_task(label, total=total)
            state["p"].update(state["t"], completed=done)
            if done >= total:
                state["p"].stop()
        else:
            extra = f" ({skipped} already done)" if skipped else ""
            ran, elapsed = done - state["skipped"], time.monotonic() - state["t0"]
            if ran > 0:
                extra += f" ({_minutes(elapsed)}" + (f", about {_minutes(elapsed / ran * (total - done))} left)"
                                                     if done < total else ")")
            print(f"{label} {done}/{total}{extra}", file=sys.stderr, flush=True)
    return update


def _minutes(seconds: float) -> str:
    """``42 s`` below two minutes, else ``14 min``."""
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.0f} min"


def _cmd_study(args) -> int:
    import time

    from swarm.pool import check_parallel
    from swarm.study import run_study

    check_parallel(args.jobs, args.cluster)
    out = Path(args.out) if args.out else Path("runs") / f"study-{Path(args.study).stem}"
    t0 = time.perf_counter()
    rows = run_study(Path(args.study), out, fast_sim, args.jobs or 2, _count_progress("runs", args.quiet),
                     cluster=args.cluster, sets=args.set or [])
    print((out / "results.md").read_text(), end="")
    print(f"{len(rows)} runs in {out} ({time.perf_counter() - t0:.0f} s): results.csv, results.md, plots/")
    failed = [r for r in rows if r["failed"]]
    for r in failed:
        print(f"swarm study: run {r['run']} failed: {r['failed']}", file=sys.stderr)
    if failed:
        print(f"swarm study: {len(failed)} of {len(rows)} runs failed (the failed column; delete a run's "
              f"folder to run it again)", file=sys.stderr)
    return 1 if failed else 0


def _scale_sim(setup, n, seed) -> dict:
    """One ``swarm scale`` mission on the fast simulator (module level: it may run in a
    spawned process)."""
    return fast_sim(setup)


def _scale_run(setup, n, seed, out: str, speedup: float) -> dict:
    """One ``swarm scale`` mission on the Zenoh runtime, into ``out/N<n>-seed<seed>``."""
    import asyncio

    from agents.launch import run_local

    return asyncio.run(run_local(setup, Path(out) / f"N{n}-seed{seed}", speedup))


def _cmd_scale(args) -> int:
    import functools

    from swarm.pool import check_parallel
    from swarm.report import plot_scale, write_table
    from swarm.study import scale

    try:
        vehicles = [int(x) for x in args.vehicles.split(",")]
        seeds = [int(x) for x in args.seeds.split(",")]
    except ValueError:
        raise InputError(f"--vehicles {args.vehicles!r} / --seeds {args.seeds!r}: expected "
                         f"comma-separated integers, e.g. 1,2,4,8") from None
    if not vehicles or min(vehicles) < 1:
        raise InputError("--vehicles: expected counts >= 1")
    check_parallel(args.jobs, args.cluster)
    jobs = args.jobs if args.jobs is not None else (1 if args.runtime else 2)
    if args.runtime and (jobs > 1 or args.cluster):
        raise InputError(f"{'--cluster' if args.cluster else '--jobs'}: with --runtime the missions run one "
                         "at a time, here (the mission clock counts the planner's wall time, which "
                         "parallel missions would stretch)")
    out = Path(args.out) if args.out else Path("runs") / f"scale-{Path(args.config).stem}-{args.mode}"
    out.mkdir(parents=True, exist_ok=True)
    run = functools.partial(_scale_run, out=str(out), speedup=args.speedup) if args.runtime else _scale_sim
    table = scale(Path(args.config), vehicles, args.mode, seeds, run, args.set or [],
                  _count_progress("runs", args.quiet), jobs=jobs, cluster=args.cluster)
    fmt = lambda v: "-" if v is None else (f"{v:.2f}" if isinstance(v, float) else str(v))  # noqa: E731
    md = write_table(table, list(table[0]), out / "scale", fmt)
    plot_scale(table, out / "scale.png", f"{Path(args.config).stem}, mode {args.mode}")
    print(md, end="")
    print(f"written: {out}/scale.csv, scale.md, scale.png")
    return 0


def _cmd_certs(args) -> int:
    from swarm import security

    folder = Path(args.dir)
    if args.action == "init":
        path = security.init_ca(folder, args.name)
        print(f"mission CA: {path} (keep {folder / 'ca.key'} off the vehicles)")
    else:
        if not args.agent:
            raise InputError("swarm certs issue: --agent ID is required, e.g. --agent uav0")
        for agent in args.agent:
            cert, key = security.issue(folder, agent, tuple(args.host or ("localhost", "127.0.0.1")))
            print(f"{agent}: {cert}, {key}")
    return 0


def _cmd_acl(args) -> int:
    from swarm import protocol, security
    from swarm.bus import LEASE_MS
    from swarm.build import vehicle_ids
    from swarm.config import load_mission_config

    # the policy names agents only: no world or planner is built for it
    cfg = load_mission_config(Path(args.config), args.set or [])
    ugvs, uavs = vehicle_ids(cfg)
    acl = security.acl_policy(protocol.Keys(cfg.name), ugvs, uavs, {protocol.sensor_id(u): u for u in ugvs})
    router = {"mode": "router", "listen": {"endpoints": [args.listen]},
              "scouting": {"multicast": {"enabled": False}},
              # the lease of `swarm router` (and of every agent), also for Eclipse's zenohd, whose
              # default is 10 s: a cut-off agent is out of the plan within 2 s
              "transport": {"link": {**security.tls_settings(Path(args.certs), security.ROUTER_ID, router=True),
                                     "tx": {"lease": LEASE_MS}}},
              "access_control": acl}
    text = security.zenoh_json5(router)
    if args.out:
        Path(args.out).write_text(text)
        print(f"router config with {len(acl['subjects'])} subjects: {args.out}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0


def _floats(text: str, n: int, flag: str, expected: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise InputError(f"{flag} {text!r}: expected {expected}")
    return values


def _cmd_autopilot(args) -> int:
    import asyncio

    from sim.autopilot import Px4Emulator

    if not 0 <= args.instance <= 254:
        raise InputError(f"--instance {args.instance}: expected 0 .. 254 (system id 1+i, ports 14580+i / 14540+i)")
    if not 0 <= args.gcs_port <= 65535:
        raise InputError(f"--gcs-port {args.gcs_port}: expected a UDP port, or 0 for no ground-station link")
    home = _floats(args.home, 2, "--home", "X,Y in metres, e.g. 1.5,1.5")
    for flag, value in (("--speedup", args.speedup), ("--flight-time-s", args.flight_time_s),
                        ("--swap-s", args.swap_s), ("--fail-after-s", args.fail_after_s)):
        if value is not None and not value > 0:
            raise InputError(f"{flag} {value}: expected a positive number")

    async def main():
        try:
            emu = await Px4Emulator(args.instance, args.vehicle, args.failsafe, speedup=args.speedup,
                                    home_enu_m=home, flight_time_s=args.flight_time_s,
                                    swap_s=args.swap_s, fail_after_s=args.fail_after_s,
                                    gcs_port=args.gcs_port or None).start()
        except OSError as exc:
            raise InputError(f"autopilot: {exc.strerror}") from None
        gcs = "" if len(emu.links) < 2 else \
            f"; ground station link bound udp 127.0.0.1:{emu.links[1].local[1]}, sending to {args.gcs_port}"
        print(f"emulated PX4 {args.vehicle} {args.instance}: bound udp 127.0.0.1:{emu.local[1]}, "
              f"sending to {emu.remote[1]} (connect with udpin:0.0.0.0:{emu.remote[1]}){gcs}; Ctrl-C stops",
              file=sys.stderr)
        try:
            await emu.until()  # a crash (already logged with its traceback) ends it non-zero
        finally:
            await emu.stop()

    try:
        asyncio.run(main())
    except KeyboardInterrupt:
        pass
    return 0


def _cmd_tdlas(args) -> int:
    import asyncio

    from agents.launch import sim_tdlas, stop_on_signals
    from sim.tdlas_device import FAULTS, run_emulator
    from swarm import protocol
    from swarm.build import build, load_truth
    from swarm.bus import Bus, config_from_args, open_session
    from swarm.config import SENSOR_SPECS, load_mission_config
    from swarm.sensors import SPECS

    if args.spec is not None and args.spec not in SENSOR_SPECS:
        raise InputError(f"--spec {args.spec!r}: expected one of {', '.join(SENSOR_SPECS)}")
    if args.fault is not None and args.fault not in FAULTS:
        raise InputError(f"--fault {args.fault!r}: expected one of {', '.join(f for f in FAULTS if f)}")
    for flag, value in (("--speedup", args.speedup), ("--fault-after-s", args.fault_after_s)):
        if value is not None and not value > 0:
            raise InputError(f"{flag} {value}: expected a positive number")
    overrides = (args.set or []) + ([f"sensor.spec={args.spec}"] if args.spec else [])
    cfg = load_mission_config(Path(args.config) if args.config else None, overrides)
    setup = build(cfg, planners=False)
    if args.ugv not in setup.ugvs:
        raise InputError(f"--ugv {args.ugv}: no rover of that id in the config; expected one of "
                         f"{', '.join(setup.ugvs)}")
    truth = load_truth(setup, need="swarm tdlas")
    sensor = sim_tdlas(setup, truth, list(setup.ugvs).index(args.ugv))
    conf = config_from_args(args, default_mode="client" if args.connect else "peer")
    speedup = args.speedup or cfg.runtime.speedup
    period_ms = SPECS[cfg.sensor.spec].response_s / speedup * 1000

    def ready(link: str) -> None:
        print(f"emulated TDLAS ({cfg.sensor.spec}: a line every {period_ms:.1f} ms of wall time) on "
              f"{args.ugv} of mission {cfg.name}; its sensor reads it with --tdlas {link}; Ctrl-C stops",
              file=sys.stderr, flush=True)

    async def main() -> int:
        stop = asyncio.Event()
        stop_on_signals(stop)
        session = open_session(conf)
        bus = Bus(session, asyncio.get_running_loop())
        try:
            return await run_emulator(sensor, args.ugv, args.link, bus, protocol.Keys(cfg.name), speedup, stop,
                                      args.fault, args.fault_after_s or 1.0, on_ready=ready)
        finally:
            bus.close()
            session.close()

    lines = asyncio.run(main())
    print(f"swarm tdlas: {lines} lines sent", file=sys.stderr)
    return 0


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


CLUSTER_HELP = ("run on a Dask cluster instead of --jobs: local:N starts N worker processes here, "
                "tcp://HOST:8786 uses a running scheduler's workers (docs/deploy.md: SLURM); a run "
                "whose worker dies is run again; needs pip install 'plume-swarm[cluster]'")


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="swarm",
        description="plume-swarm: 3-D gas-plume tomography with rovers (TDLAS) and drones "
                    "(retro-reflector). See README.md and docs/.")
    ap.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sim = sub.add_parser("sim", help="run one mission in the fast simulator",
                         description="Run one mission in the fast discrete-event simulator and "
                                     "write a run folder: config.yaml, messages.log, beams.csv, "
                                     "summary.json, recording.rrd, estimate.npy, truth.npy (and "
                                     "std.npy with the smooth reconstruction); see README.md, "
                                     "'The run folder'.")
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
    run.add_argument("--secure", action="store_true",
                     help="as --processes, with a mission CA and a certificate per agent; the router "
                          "accepts only mutual TLS and enforces `swarm acl`'s access control")
    run.add_argument("--view", action="store_true",
                     help="stream live to the rerun viewer at 127.0.0.1:9876 (started if none runs)")
    run.add_argument("--view-url", metavar="URL",
                     help="stream live to this rerun viewer or server, e.g. rerun+http://127.0.0.1:9876/proxy")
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
    ag.add_argument("--mavlink", metavar="LINK",
                    help="vehicle agents with runtime.driver mavlink: the autopilot link, "
                         "udp:HOST:PORT or serial:DEVICE[:BAUD] (default udp:127.0.0.1:14540+instance)")
    ag.add_argument("--tdlas", metavar="LINK",
                    help="a sensor agent with runtime.sensor device: the TDLAS link, serial:DEVICE[:BAUD], "
                         "tcp:HOST:PORT or udp:HOST:PORT (default runtime.tdlas_link)")
    add_zenoh_flags(ag)
    ag.set_defaults(func=_cmd_agent)

    ro = sub.add_parser("router", help="run a Zenoh router (a Python session in router mode)",
                        description="A Zenoh router for agents in client mode. Default listen "
                                    "endpoint tcp/127.0.0.1:7447.")
    add_zenoh_flags(ro, modes=())  # a router is a router: no --mode
    ro.set_defaults(func=_cmd_router)

    vw = sub.add_parser("view", help="open a run's recording.rrd in the rerun viewer",
                        description="Open RUN_DIR/recording.rrd in the rerun viewer; with --web serve "
                                    "the web viewer on localhost instead.")
    vw.add_argument("run", metavar="RUN_DIR")
    vw.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1")
    vw.set_defaults(func=_cmd_view)

    rp = sub.add_parser("report", help="plots (PNG) of one or several run folders",
                        description="Write plots into RUN_DIR/plots for each run: plume error over "
                                    "beams, mission time and rover distance; distances over time; "
                                    "slices and a 3-D view of the estimate next to the truth. With "
                                    "several runs also a comparison folder.")
    rp.add_argument("runs", nargs="+", metavar="RUN_DIR")
    rp.add_argument("--out", metavar="DIR", help="comparison folder (default runs/comparison-<time>)")
    rp.set_defaults(func=_cmd_report)

    st = sub.add_parser("study", help="a parameter study: many fast-simulator runs, one table",
                        description="Run every combination a study file names (grid x list) as "
                                    "parallel processes, or on a Dask cluster (--cluster); finished "
                                    "runs are skipped, so it resumes. "
                                    "Writes results.csv, results.md and plots/.")
    st.add_argument("study", help="study YAML, e.g. configs/studies/thesis_r.yaml")
    st.add_argument("--jobs", type=int, default=None, help="parallel runs, as spawned processes here (default 2)")
    st.add_argument("--cluster", metavar="ADDRESS", help=CLUSTER_HELP)
    st.add_argument("--out", metavar="DIR", help="study folder (default runs/study-<name>)")
    st.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="override a config key in every run, as the study's own set does, e.g. "
                         "--set sensor.spec=rlgd100 --set ugv.gnss=rtk; repeatable; give --out too, "
                         "to keep such a study apart from the plain one")
    st.add_argument("-q", "--quiet", action="store_true", help="no progress display")
    st.set_defaults(func=_cmd_study)

    scl = sub.add_parser("scale", help="the swarm-scaling experiment",
                         description="Time to reach plume error 0.5 / 0.37 / 0.3 with N rovers and N "
                                     "drones for each N, and the scaling efficiency; on the fast "
                                     "simulator, or on the Zenoh runtime with --runtime.")
    scl.add_argument("config", help="mission or sim config YAML")
    scl.add_argument("--vehicles", default="1,2,4,8", help="comma-separated N (default 1,2,4,8)")
    scl.add_argument("--mode", choices=("pairs", "sections", "free"), default="pairs",
                     help="how the N rovers and N drones share the work: pairs, sections of the "
                          "area, or a free swarm (swarm.mode; default pairs)")
    scl.add_argument("--seeds", default="1", help="comma-separated seeds; the median is reported")
    scl.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key")
    scl.add_argument("--runtime", action="store_true", help="run each mission on the Zenoh runtime")
    scl.add_argument("--speedup", type=float, default=50.0, help="with --runtime (default 50)")
    scl.add_argument("--jobs", type=int, default=None,
                     help="parallel runs (default 2 on the fast simulator; 1, the only choice, with --runtime)")
    scl.add_argument("--cluster", metavar="ADDRESS", help=CLUSTER_HELP + " (fast simulator only)")
    scl.add_argument("--out", metavar="DIR", help="output folder (default runs/scale-<config>-<mode>)")
    scl.add_argument("-q", "--quiet", action="store_true", help="no progress display")
    scl.set_defaults(func=_cmd_scale)

    apl = sub.add_parser("autopilot", help="run one emulated PX4 autopilot (MAVLink over UDP)",
                         description="A MAVLink autopilot emulator that behaves on the wire as PX4 "
                                     "does (simulation): binds UDP 14580+I on 127.0.0.1 and sends to "
                                     "14540+I (the companion's link); a ground station's link binds "
                                     "18570+I and sends to 14550. See sim/autopilot.py for what it covers.")
    apl.add_argument("--instance", type=int, default=0, metavar="I",
                     help="PX4 instance number: binds UDP 14580+I and sends to 14540+I (default 0)")
    apl.add_argument("--vehicle", choices=("quad", "rover"), default="quad",
                     help="a quadcopter (flies, battery-limited) or a ground rover (default quad)")
    apl.add_argument("--failsafe", choices=("hold", "rtl"), default="hold",
                     help="mode after the offboard stream is lost for 1 s")
    apl.add_argument("--home", default="0,0", metavar="X,Y",
                     help="launch point in the mission frame (ENU m from the map's south-west "
                          "corner): places the vehicle's global position; default 0,0")
    apl.add_argument("--speedup", type=float, default=1.0,
                     help="vehicle motion and telemetry run this many times faster than real time "
                          "(as SITL's speed factor); safety timers stay real time")
    apl.add_argument("--flight-time-s", type=float, default=1080.0,
                     help="battery flight time of a quad, s (PX4's failsafes: RTL at 7 %%, land at 5 %%)")
    apl.add_argument("--swap-s", type=float, default=None,
                     help="a ground crew swaps a landed, disarmed quad's battery after this many s")
    apl.add_argument("--gcs-port", type=int, default=14550, metavar="PORT",
                     help="the ground-station link (bound on 18570+I, as PX4 SITL) sends here until a "
                          "ground station talks to it; 0: no such link; default 14550")
    apl.add_argument("--fail-after-s", type=float, default=None, metavar="S",
                     help="fault drill: the physics task crashes after S s of vehicle time "
                          "(the emulator then exits with status 1)")
    apl.set_defaults(func=_cmd_autopilot)

    td = sub.add_parser("tdlas", help="run one emulated TDLAS device, aimed from a mission's bus",
                        description="A TDLAS device emulator (simulation, sim/tdlas_device.py): streams "
                                    "the $TDLAS line format (docs/deploy.md, 'Wiring a TDLAS') at the "
                                    "device's rate, one line per response time (divided by --speedup), "
                                    "each a reading of the config's simulated plume along the beam from "
                                    "rover --ugv to the drone of its current task. It learns that beam "
                                    "from the mission's bus, as the rover's gimbal would: the rover's "
                                    "tasks, both vehicles' arrival statuses and their state messages; "
                                    "with no beam aimed it reports no return (NORET). A sensor agent with "
                                    "runtime.sensor: device reads it (swarm agent sensor --tdlas LINK).")
    td.add_argument("config", nargs="?", help="mission config YAML (default: every key's default)")
    td.add_argument("--link", required=True, metavar="LINK",
                    help="where to serve the lines: tcp:HOST:PORT (listen; port 0: any free port), "
                         "udp:HOST:PORT (send datagrams to), pty (a new pseudo-terminal; its name is "
                         "printed) or serial:DEVICE[:BAUD] (write to one end of a serial line)")
    td.add_argument("--spec", metavar="SPEC",
                    help="the device's datasheet: ideal, rlgd100, ici or u10 (default sensor.spec)")
    td.add_argument("--ugv", default="ugv0", help="the rover that carries it (default ugv0)")
    td.add_argument("--speedup", type=float, default=None,
                    help="lines come this many times faster than the device's rate, as the mission "
                         "clock runs (default runtime.speedup)")
    td.add_argument("--fault", metavar="FAULT",
                    help="fault drill: silent (never a line), stop (silent after --fault-after-s), "
                         "garbage, checksum (a wrong checksum on every line) or saturated")
    td.add_argument("--fault-after-s", type=float, default=None, metavar="S",
                    help="with --fault stop: wall seconds of good lines first (default 1)")
    td.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key")
    add_zenoh_flags(td)
    td.set_defaults(func=_cmd_tdlas)

    ce = sub.add_parser("certs", help="a mission CA and agent certificates (mutual TLS)",
                        description="`init DIR` creates DIR/ca.pem and ca.key; `issue DIR --agent ID` "
                                    "issues DIR/ID.pem and ID.key (CN = ID) signed by it. Agent ids are "
                                    "ugv0, uav0, tdlas_ugv0, allocator; the router's is 'router'.")
    ce.add_argument("action", choices=("init", "issue"))
    ce.add_argument("dir", metavar="DIR")
    ce.add_argument("--agent", action="append", metavar="ID", help="agent id (repeatable)")
    ce.add_argument("--host", action="append", default=None, metavar="NAME_OR_IP",
                    help="subject alternative names (the router's address; default localhost, 127.0.0.1)")
    ce.add_argument("--name", default="plume-swarm mission", help="CA name")
    ce.set_defaults(func=_cmd_certs)

    acl = sub.add_parser("acl", help="a secure router config (mutual TLS + access control) for a mission",
                         description="Write a Zenoh router config for the mission: TLS only, mutual TLS "
                                     "with the CA in --certs, and an access-control policy in which each "
                                     "agent may publish only its own keys and subscribe only to its own "
                                     "goals, tasks and the shared estimate (docs/reliability.md).")
    acl.add_argument("config", help="mission config YAML")
    acl.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key")
    acl.add_argument("--certs", default="certs", metavar="DIR", help="folder from `swarm certs` (default certs)")
    acl.add_argument("--listen", default="tls/127.0.0.1:7447", metavar="ENDPOINT")
    acl.add_argument("--out", metavar="FILE", help="write here instead of stdout")
    acl.set_defaults(func=_cmd_acl)

    sc = sub.add_parser("scenarios", help="generate or list the thesis scenarios",
                        description="The 5 thesis maps x 8 plumes (the thesis' 5 and 3 leaks). "
                                    "'generate' writes the maps (PNG) and plumes (.npy); 'list' "
                                    "shows the 40 combinations.")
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
    except RuntimeError as exc:  # a vehicle that cannot be reached, a mission that cannot go on
        if type(exc).__module__.startswith(("agents", "swarm", "sim")) or type(exc) is RuntimeError:
            print(f"swarm: error: {exc}", file=sys.stderr)
            return 1
        raise
    except KeyboardInterrupt:
        print("swarm: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
