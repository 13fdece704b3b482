"""``swarm study``: parameter sweeps; ``swarm scale``: the swarm-scaling experiment.

A study file names a base config and the runs to make from it::

    name: thesis_r
    base: configs/sim/random.yaml        # relative to the study file, or the working dir
    set: {beams: 2000}                   # overrides for every run
    grid:                                # every combination of these ...
      reconstruction.r: [0.01, 0.1, 1, 2]
      seed: [1, 2, 3]
    list:                                # ... times each of these (optional)
      - {scenario.map: M0-0}
      - {scenario.map: M2-2}

Each run goes into ``<out>/runs/<id>/`` (a normal run folder, written at once when the run
has finished); a run whose summary.json is complete is skipped, so a study resumes where it
stopped. Results: ``results.csv``,
``results.md`` and comparison plots in ``<out>/plots/``.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import os
import re
from concurrent.futures import as_completed
from pathlib import Path
from typing import Any, Dict, List

import yaml
from pydantic import BaseModel, ConfigDict, Field

from swarm.config import config_path, load_mission_config, load_yaml, parse_override, validate
from swarm.errors import InputError
from swarm.pool import executor
from swarm.report import write_table

RESULT_COLUMNS = ("run", "plume_error", "time_to_0.5_s", "time_to_0.37_s", "time_to_0.3_s",
                  "time_to_0.2_s", "time_to_0.1_s", "coverage_2std", "coverage_2std_plume",
                  "mission_time_s", "ugv_distance_m", "uav_distance_m", "beams", "wall_time_s", "failed")


class StudyConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = "study"
    base: str
    set: Dict[str, Any] = {}
    grid: Dict[str, List[Any]] = {}
    list: List[Dict[str, Any]] = Field(default_factory=lambda: [])  # noqa: A003 (the file's key)


def _flat(v) -> str:
    return yaml.safe_dump(v, default_flow_style=True).strip().removesuffix("...").strip()


def expand(study: StudyConfig) -> list[dict[str, Any]]:
    """Every run's overrides, in a stable order."""
    keys = list(study.grid)
    combos = [dict(zip(keys, vals)) for vals in itertools.product(*(study.grid[k] for k in keys))] or [{}]
    entries = study.list or [{}]
    return [{**study.set, **c, **e} for c in combos for e in entries]


def run_configs(base: Path, runs: list[dict[str, Any]]) -> list:
    """Each run's validated mission config: ``base`` with the run's overrides (as from
    :func:`expand`); the first invalid one is an InputError naming its key."""
    return [load_mission_config(base, [f"{k}={_flat(v)}" for k, v in o.items()]) for o in runs]


def run_id(overrides: dict[str, Any], varying: list[str]) -> str:
    parts = [f"{k.split('.')[-1]}={_flat(overrides[k])}" for k in varying if k in overrides]
    slug = re.sub(r"[^A-Za-z0-9_.=+-]+", "_", "_".join(parts) or "base")[:80]
    digest = hashlib.sha1(json.dumps(overrides, sort_keys=True, default=str).encode()).hexdigest()[:6]
    return f"{slug}-{digest}"


def load_study(path: Path) -> tuple[StudyConfig, Path]:
    path = config_path(path)  # a shipped study by name: its base is found beside it
    study = validate(StudyConfig, load_yaml(path), f"study {path}")
    base = Path(study.base)
    if not base.is_absolute() and not base.exists():
        base = Path(path).parent / base
    if not base.exists():
        raise InputError(f"study {path}: base: {study.base}: file not found")
    return study, base


def _run_one(rid: str, cfg, simulate) -> tuple[dict, dict[str, bytes]]:
    """One run (in a worker: a spawned process or a Dask worker, maybe on another host).

    ``simulate(setup, run_folder)`` writes into a private temporary folder; the run comes
    back as its summary and its files, and only the client writes them into the study
    (:func:`_store`). So a worker that dies mid-run leaves nothing behind, a run that the
    scheduler re-runs elsewhere cannot meet a half-written copy of itself, and the workers
    need no file system shared with the client."""
    import shutil
    import tempfile

    from swarm.build import build
    from swarm.config import dump
    from swarm.runlog import RunFolder, csv_columns

    tmp = Path(tempfile.mkdtemp(prefix="swarm-run-"))
    try:
        folder = tmp / rid
        try:
            summary = simulate(build(cfg), RunFolder(folder, dump(cfg), columns=csv_columns(cfg)))
        except (RuntimeError, InputError) as exc:
            # a mission that cannot go on (no target can be measured), or a method this run's
            # world does not admit (a pattern that fits nowhere in its free space; every
            # config was valid before the study started): the run is over, and the study
            # goes on; its summary says why, and its beams so far are kept
            summary = {"failed": f"{type(exc).__name__}: {exc}", "interrupted": False}
            folder.mkdir(exist_ok=True)   # a run that could not be built has none yet
            (folder / "summary.json").write_text(json.dumps(summary, indent=2))
        files = {p.relative_to(folder).as_posix(): p.read_bytes()
                 for p in sorted(folder.rglob("*")) if p.is_file()}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return summary, files


PARTIAL = ".partial"


def _store(folder: Path, files: dict[str, bytes]) -> None:
    """Write a finished run's files as ``folder`` at once: into a hidden sibling, then a
    rename. An earlier unfinished attempt in ``folder`` is replaced."""
    import shutil

    tmp = folder.with_name(f".{folder.name}{PARTIAL}")
    shutil.rmtree(tmp, ignore_errors=True)
    for rel, data in files.items():
        path = tmp / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    if folder.exists():
        shutil.rmtree(folder)
    os.replace(tmp, folder)


def _done(folder: Path) -> dict | None:
    try:
        s = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    return None if s.get("interrupted") else s


def _older_names(runs_dir: Path, ids: list[str], cfgs: list) -> dict[str, Path]:
    """Run folders of this study under another name: the same digest and the same config
    (``config.yaml`` byte for byte), where the name's readable part differs because the
    study's keys came in another order (an entry of its list removed or reordered). So a
    resume finds them; ``{run id: its folder now}``."""
    if not runs_dir.is_dir():
        return {}
    by_digest: dict[str, list[Path]] = {}
    for d in runs_dir.iterdir():
        if d.is_dir() and not d.name.startswith("."):
            by_digest.setdefault(d.name.rsplit("-", 1)[-1], []).append(d)
    from swarm.config import dump

    out = {}
    for rid, cfg in zip(ids, cfgs):
        if (runs_dir / rid).exists():
            continue
        text = None
        for d in by_digest.get(rid.rsplit("-", 1)[-1], []):
            text = text or dump(cfg)
            with contextlib.suppress(OSError):
                if d.name not in ids and (d / "config.yaml").read_text() == text:
                    out[rid] = d
                    break
    return out


def run_all(pool, fn, jobs: dict, on_result) -> None:
    """Submit ``fn(*args)`` for every ``key: args`` in ``jobs`` to ``pool`` (an Executor)
    and call ``on_result(key, result)`` in this process as each one finishes: the one job
    loop of studies and ``swarm scale``, whatever executes them."""
    futures = {pool.submit(fn, *args): key for key, args in jobs.items()}
    try:
        for fut in as_completed(futures):
            on_result(futures[fut], fut.result())
    except BaseException:
        # the study stops: the runs not started yet are not run for nobody (the executor's
        # exit waits for those running)
        for fut in futures:
            fut.cancel()
        raise


def run_study(path: Path, out: Path, simulate, jobs: int = 1, on_progress=None,
              cluster: str | None = None, sets: list[str] = ()) -> list[dict]:
    """Run (or resume) a study (a path or a shipped study's name); returns one result row per run.

    ``sets`` (``KEY=VALUE``, as ``swarm study --set``) are added to the study's ``set``:
    the same study under other conditions (a sensor, GNSS), its runs named apart from the
    plain study's (:func:`run_id`). A key the grid or the list varies is refused.

    ``simulate(setup, run_folder) -> summary`` runs one mission into its run folder, in a
    worker process (so a module-level function); the composition root (``swarm.cli``)
    passes the fast simulator. The runs go to ``jobs`` spawned processes, or to the Dask
    ``cluster`` named (``swarm.pool``); either gives the same run folders and results."""
    path = config_path(path)
    study, base = load_study(path)
    varying = [k for k in {**study.grid, **{k: 0 for e in study.list for k in e}}]
    extra = dict(parse_override(item) for item in sets)
    for k in extra:
        if k in varying:
            raise InputError(f"--set {k}: the study {path} varies {k} itself (its grid or list); "
                             f"expected a key it keeps fixed")
    study = study.model_copy(update={"set": {**study.set, **extra}})
    runs = expand(study)
    cfgs = run_configs(base, runs)   # every one valid before anything starts
    ids = [run_id(o, varying) for o in runs]
    out.mkdir(parents=True, exist_ok=True)
    (out / "study.yaml").write_text(Path(path).read_text() + "".join(f"# with --set {item}\n" for item in sets))
    results: dict[str, dict] = {}
    todo = {}
    renamed = _older_names(out / "runs", ids, cfgs)
    for rid, cfg in zip(ids, cfgs):
        if rid in renamed:
            renamed[rid].rename(out / "runs" / rid)
        s = _done(out / "runs" / rid)
        if s is not None:
            results[rid] = s
        else:
            todo[rid] = (rid, cfg, simulate)
    if on_progress:
        on_progress(len(results), len(runs), skipped=len(results))
    if todo:
        (out / "runs").mkdir(exist_ok=True)

        def finished(rid, result):
            summary, files = result
            _store(out / "runs" / rid, files)
            results[rid] = summary
            if on_progress:
                on_progress(len(results), len(runs))

        with executor(jobs, cluster) as pool:
            run_all(pool, _run_one, todo, finished)
    rows = [_row(rid, o, results[rid], varying) for rid, o in zip(ids, runs)]
    write_results(rows, out, varying)
    from swarm.report import load_run, plot_comparison, plot_method_bands

    loaded = [None if "failed" in results[rid] else load_run(out / "runs" / rid) for rid in ids]
    plot_comparison([r for r in loaded if r is not None], out / "plots")
    if len(study.list) > 1:   # methods: the median and range of each list entry over the grid
        n = len(study.list)   # expand(): each grid point runs the entries in order
        plot_method_bands({", ".join(f"{k}={_flat(v)}" for k, v in e.items()) or "base":
                           [r for r in loaded[j::n] if r is not None]
                           for j, e in enumerate(study.list)}, out / "plots")
    return rows


def _row(rid, overrides, s, varying) -> dict:
    t = s.get("time_to_error_s", {})
    row = {"run": rid}
    row.update({k: _flat(overrides.get(k)) for k in varying})
    if "failed" in s:
        return {**row, **{k: None for k in RESULT_COLUMNS[1:-1]}, "failed": s["failed"]}
    row.update({"plume_error": round(s["plume_error"], 4), "time_to_0.5_s": t.get("0.5"),
                "time_to_0.37_s": t.get("0.37"), "time_to_0.3_s": t.get("0.3"),
                "time_to_0.2_s": t.get("0.2"), "time_to_0.1_s": t.get("0.1"),
                "coverage_2std": s.get("coverage_2std"), "coverage_2std_plume": s.get("coverage_2std_plume"),
                "mission_time_s": round(s["mission_time_s"], 1), "ugv_distance_m": round(s["ugv_distance_m"], 1),
                "uav_distance_m": round(s["uav_distance_m"], 1), "beams": s["beams"],
                "wall_time_s": round(s["wall_time_s"], 2), "failed": None})
    return row


def write_results(rows: list[dict], out: Path, varying: list[str]) -> None:
    def cell(v):
        if v is None:
            return "-"
        return f"{v:.1f}" if isinstance(v, float) and abs(v) >= 10 else str(v)

    write_table(rows, ["run", *varying, *RESULT_COLUMNS[1:]], out / "results", cell)


def _scale_one(cfg, run, n: int, seed: int) -> dict:
    """One run of ``swarm scale`` (in a worker process with ``jobs`` > 1 or a cluster)."""
    from swarm.build import build

    return run(build(cfg), n, seed)


def scale(config: Path, vehicles: list[int], mode: str, seeds: list[int], run, overrides: list[str] = (),
          on_progress=None, jobs: int = 1, cluster: str | None = None) -> list[dict]:
    """Time to reach the plume-error thresholds for N = each of ``vehicles``.

    N rovers and N drones per run (``mode`` pairs, sections or free); the median over
    ``seeds``. Efficiency at 0.37: T(1) / (N T(N)), with T(1) from the first N given.
    ``run(setup, n, seed) -> summary`` runs one mission (the fast simulator, or the runtime:
    the composition root chooses); with ``jobs`` > 1 the runs go to that many spawned
    processes, with ``cluster`` to a Dask cluster (``swarm.pool``), so ``run`` must be
    picklable (a module-level function or a partial of one).
    """
    import statistics

    def sets(n, seed):
        return [*overrides, f"seed={seed}", f"swarm.mode={mode}", f"swarm.ugvs={n}", f"swarm.uavs={n}"]

    # every config is checked before the first mission starts
    todo = {(n, seed): (load_mission_config(config, sets(n, seed)), run, n, seed)
            for n in vehicles for seed in seeds}
    summaries: dict[tuple[int, int], dict] = {}

    def done(key, summary):
        summaries[key] = summary
        if on_progress:
            on_progress(len(summaries), len(todo))

    if jobs <= 1 and cluster is None:  # here, in this process (the runtime's missions)
        for key, args in todo.items():
            done(key, _scale_one(*args))
    else:
        with executor(jobs, cluster) as pool:
            run_all(pool, _scale_one, todo, done)
    table = []
    for n in vehicles:
        runs = [summaries[(n, seed)] for seed in seeds]
        times = {k: [s["time_to_error_s"][k] for s in runs] for k in ("0.5", "0.37", "0.3")}
        med = {k: (statistics.median(v) if all(x is not None for x in v) else None) for k, v in times.items()}
        table.append({"N": n, **{f"to_{k}_s": v for k, v in med.items()},
                      "plume_error": statistics.median(s["plume_error"] for s in runs)})
    t1, n1 = table[0]["to_0.37_s"], table[0]["N"]
    for row in table:
        t = row["to_0.37_s"]
        row["efficiency"] = None if t is None or t1 is None else (t1 * n1) / (row["N"] * t)
    return table
