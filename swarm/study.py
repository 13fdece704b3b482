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

Each run goes into ``<out>/runs/<id>/`` (a normal run folder); a run whose summary.json is
complete is skipped, so a study resumes where it stopped. Results: ``results.csv``,
``results.md`` and comparison plots in ``<out>/plots/``.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import re
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Dict, List

import yaml
from pydantic import BaseModel, ConfigDict, Field

from swarm.config import config_path, load_mission_config, load_yaml, validate
from swarm.errors import InputError
from swarm.threads import child_blas_threads
from swarm.report import write_table

RESULT_COLUMNS = ("run", "plume_error", "time_to_0.5_s", "time_to_0.37_s", "time_to_0.3_s",
                  "time_to_0.2_s", "time_to_0.1_s", "coverage_2std",
                  "mission_time_s", "ugv_distance_m", "uav_distance_m", "beams", "wall_time_s")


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


def _run_one(base: str, overrides: dict[str, Any], out: str, simulate) -> dict:
    """One run into the run folder ``out`` (child process): ``simulate(setup, run_folder)``."""
    from swarm.build import build
    from swarm.config import dump
    from swarm.runlog import RunFolder, beam_columns

    cfg = load_mission_config(Path(base), [f"{k}={_flat(v)}" for k, v in overrides.items()])
    setup = build(cfg)
    folder = Path(out)
    if folder.exists():
        import shutil

        shutil.rmtree(folder)  # an unfinished earlier attempt
    return simulate(setup, RunFolder(folder, dump(cfg), columns=beam_columns(cfg)))


def _done(folder: Path) -> dict | None:
    try:
        s = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    return None if s.get("interrupted") else s


def run_study(path: Path, out: Path, simulate, jobs: int = 1, on_progress=None) -> list[dict]:
    """Run (or resume) a study (a path or a shipped study's name); returns one result row per run.

    ``simulate(setup, run_folder) -> summary`` runs one mission into its run folder, in a
    spawned process (so a module-level function); the composition root (``swarm.cli``)
    passes the fast simulator."""
    path = config_path(path)
    study, base = load_study(path)
    runs = expand(study)
    varying = [k for k in {**study.grid, **{k: 0 for e in study.list for k in e}}]
    # validate every run's config before starting anything
    for o in runs:
        load_mission_config(base, [f"{k}={_flat(v)}" for k, v in o.items()])
    ids = [run_id(o, varying) for o in runs]
    out.mkdir(parents=True, exist_ok=True)
    (out / "study.yaml").write_text(Path(path).read_text())
    results: dict[str, dict] = {}
    todo = []
    for rid, o in zip(ids, runs):
        s = _done(out / "runs" / rid)
        if s is not None:
            results[rid] = s
        else:
            todo.append((rid, o))
    if on_progress:
        on_progress(len(results), len(runs), skipped=len(results))
    if todo:
        with child_blas_threads(1) if jobs > 1 else contextlib.nullcontext(), \
                ProcessPoolExecutor(max_workers=max(1, jobs), mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(_run_one, str(base), o, str(out / "runs" / rid), simulate): rid
                       for rid, o in todo}
            for fut in as_completed(futures):
                results[futures[fut]] = fut.result()
                if on_progress:
                    on_progress(len(results), len(runs))
    rows = [_row(rid, o, results[rid], varying) for rid, o in zip(ids, runs)]
    write_results(rows, out, varying)
    from swarm.report import load_run, plot_comparison, plot_method_bands

    loaded = [load_run(out / "runs" / rid) for rid in ids]
    plot_comparison(loaded, out / "plots")
    if len(study.list) > 1:   # methods: the median and range of each list entry over the grid
        n = len(study.list)   # expand(): each grid point runs the entries in order
        plot_method_bands({", ".join(f"{k}={_flat(v)}" for k, v in e.items()) or "base": loaded[j::n]
                           for j, e in enumerate(study.list)}, out / "plots")
    return rows


def _row(rid, overrides, s, varying) -> dict:
    t = s.get("time_to_error_s", {})
    row = {"run": rid}
    row.update({k: _flat(overrides.get(k)) for k in varying})
    row.update({"plume_error": round(s["plume_error"], 4), "time_to_0.5_s": t.get("0.5"),
                "time_to_0.37_s": t.get("0.37"), "time_to_0.3_s": t.get("0.3"),
                "time_to_0.2_s": t.get("0.2"), "time_to_0.1_s": t.get("0.1"),
                "coverage_2std": s.get("coverage_2std"),
                "mission_time_s": round(s["mission_time_s"], 1), "ugv_distance_m": round(s["ugv_distance_m"], 1),
                "uav_distance_m": round(s["uav_distance_m"], 1), "beams": s["beams"],
                "wall_time_s": round(s["wall_time_s"], 2)})
    return row


def write_results(rows: list[dict], out: Path, varying: list[str]) -> None:
    def cell(v):
        if v is None:
            return "-"
        return f"{v:.1f}" if isinstance(v, float) and abs(v) >= 10 else str(v)

    write_table(rows, ["run", *varying, *RESULT_COLUMNS[1:]], out / "results", cell)


def _scale_one(config: str, overrides: list[str], run, n: int, seed: int) -> dict:
    """One run of ``swarm scale`` (in a spawned process with ``jobs`` > 1)."""
    from swarm.build import build

    return run(build(load_mission_config(Path(config), overrides)), n, seed)


def scale(config: Path, vehicles: list[int], mode: str, seeds: list[int], run, overrides: list[str] = (),
          on_progress=None, jobs: int = 1) -> list[dict]:
    """Time to reach the plume-error thresholds for N = each of ``vehicles``.

    N rovers and N drones per run (``mode`` pairs, sections or free); the median over
    ``seeds``. Efficiency at 0.37: T(1) / (N T(N)), with T(1) from the first N given.
    ``run(setup, n, seed) -> summary`` runs one mission (the fast simulator, or the runtime:
    the composition root chooses); with ``jobs`` > 1 the runs go to that many spawned
    processes, so ``run`` must be picklable (a module-level function or a partial of one).
    """
    import statistics

    def sets(n, seed):
        return [*overrides, f"seed={seed}", f"swarm.mode={mode}", f"swarm.ugvs={n}", f"swarm.uavs={n}"]

    todo = [(n, seed) for n in vehicles for seed in seeds]
    for n, seed in todo:  # every config is checked before the first mission starts
        load_mission_config(config, sets(n, seed))
    summaries: dict[tuple[int, int], dict] = {}

    def done(key, summary):
        summaries[key] = summary
        if on_progress:
            on_progress(len(summaries), len(todo))

    if jobs <= 1:
        for n, seed in todo:
            done((n, seed), _scale_one(str(config), sets(n, seed), run, n, seed))
    else:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(_scale_one, str(config), sets(n, seed), run, n, seed): (n, seed)
                       for n, seed in todo}
            for fut in as_completed(futures):
                done(futures[fut], fut.result())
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
