"""What the commands write for people to read: plots (PNG, matplotlib) and result tables.

``swarm report`` plots one or several run folders; ``swarm study`` and ``swarm scale`` write
their tables with :func:`write_table` (CSV and Markdown) and ``swarm scale`` its plot with
:func:`plot_scale`.

Per run, into ``RUN_DIR/plots/``:

* ``error_vs_beams.png``, ``error_vs_time.png``, ``error_vs_ugv_distance.png``;
* ``distance_vs_time.png``: distance travelled by the rovers and the drones;
* ``slices.png``: x, y and z slices through the true plume's centre of mass, estimate next
  to truth (as the thesis' figures 5.21-5.27);
* ``estimate_3d.png``: the estimate and the truth as 3-D voxel clouds.

With several runs, ``comparison/`` gets the three error plots with one line per run, each
named by the config keys in which it differs from the others; a log x axis where the runs'
spans differ more than tenfold, so that a short run is not a sliver beside a long one.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from swarm.errors import InputError, require
from swarm.runlog import read_beams
from swarm.world import CONCENTRATION_UNIT

_ERROR_AXES = (("beam", "beams", "valid beams"), ("time_s", "time", "mission time (s)"),
               ("ugv_distance_m", "ugv_distance", "rover distance travelled (m)"))


def load_run(run_dir: Path) -> dict:
    """Read a run folder's beams.csv, summary.json and estimate/truth grids."""
    run_dir = Path(run_dir)
    beams = run_dir / "beams.csv"
    if not beams.exists():
        raise InputError(f"run folder {run_dir}: no beams.csv (expected a folder written by "
                         f"swarm sim or swarm run)")
    rows = read_beams(beams)
    cols = {}
    for key in ("beam", "time_s", "ugv_distance_m", "uav_distance_m", "plume_error"):
        # an empty plume error: the truth was not known (a field mission)
        cols[key] = np.array([float(r[key]) if r[key] != "" else np.nan for r in rows]) if rows else np.zeros(0)
    per_vehicle = {}
    for r in rows:
        per_vehicle.setdefault(("ugv", r["ugv_id"]), []).append((float(r["time_s"]), float(r["ugv_distance_m"])))
        per_vehicle.setdefault(("uav", r["uav_id"]), []).append((float(r["time_s"]), float(r["uav_distance_m"])))
    summary = json.loads((run_dir / "summary.json").read_text()) if (run_dir / "summary.json").exists() else {}
    grids = {k: np.load(run_dir / f"{k}.npy") for k in ("estimate", "truth") if (run_dir / f"{k}.npy").exists()}
    config = {}
    if (run_dir / "config.yaml").exists():
        import yaml

        config = yaml.safe_load((run_dir / "config.yaml").read_text()) or {}
    return {"dir": run_dir, "name": summary.get("name", run_dir.name), "cols": cols, "rows": len(rows),
            "per_vehicle": per_vehicle, "summary": summary, "config": config, **grids}


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def run_labels(runs: list[dict]) -> list[str]:
    """A legend label per run: the config keys whose values differ between the runs
    (``r=0.01, seed=2``), by their last part unless that is ambiguous; the run's name or
    folder where the configs are the same or unknown."""
    flat = [_flatten(r.get("config") or {}) for r in runs]
    keys = sorted({k for f in flat for k in f})
    differ = [k for k in keys if len({repr(f.get(k)) for f in flat}) > 1]
    short = {k: k.rsplit(".", 1)[-1] for k in differ}
    if len(set(short.values())) < len(short):
        short = {k: k for k in differ}
    labels = [", ".join(f"{short[k]}={f.get(k)}" for k in differ) for f in flat]
    if len(runs) > 1 and all(labels) and len(set(labels)) == len(labels):
        return labels
    names = [r["name"] for r in runs]
    return names if len(set(names)) == len(names) else [r["dir"].name for r in runs]


def _thresholds(ax) -> None:
    """The threshold lines, labelled at the right end of the axes."""
    from swarm.tally import MARKED_THRESHOLDS

    for thr in MARKED_THRESHOLDS:
        ax.axhline(thr, color="grey", lw=0.6, ls=":")
        ax.annotate(f"{thr}", xy=(1.0, thr), xycoords=("axes fraction", "data"), xytext=(3, 0),
                    textcoords="offset points", va="center", fontsize=8, color="dimgrey")


def centre_of_mass(grid: np.ndarray) -> tuple[int, int, int]:
    """The voxel (z, y, x) nearest to the concentration-weighted centre of ``grid`` (NaN,
    obstacles, count as 0); the grid's centre when it holds no mass."""
    w = np.clip(np.nan_to_num(grid, nan=0.0), 0, None)
    total = w.sum()
    if total <= 0:
        return tuple(int(n // 2) for n in grid.shape)
    idx = np.indices(grid.shape).reshape(len(grid.shape), -1)
    c = idx @ w.ravel() / total
    return tuple(int(min(max(round(v), 0), n - 1)) for v, n in zip(c, grid.shape))


def _fleet_distance(run, kind):
    """Total distance of all vehicles of one kind over time (step functions summed)."""
    events = sorted({t for (k, _), pts in run["per_vehicle"].items() if k == kind for t, _ in pts})
    total = np.zeros(len(events))
    for (k, _), pts in run["per_vehicle"].items():
        if k != kind:
            continue
        ts = np.array([p[0] for p in pts])
        ds = np.array([p[1] for p in pts])
        idx = np.searchsorted(ts, events, side="right") - 1
        total += np.where(idx >= 0, ds[np.clip(idx, 0, None)], 0.0)
    return np.array(events), total


def pyplot():
    """matplotlib.pyplot on the file-only Agg backend."""
    require("matplotlib").use("Agg")
    return require("matplotlib.pyplot")


def plot_run(run: dict) -> list[Path]:
    """Write the per-run plots; returns their paths."""
    plt = pyplot()
    out = run["dir"] / "plots"
    out.mkdir(exist_ok=True)
    c, name, written = run["cols"], run["name"], []
    for key, stem, label in _ERROR_AXES:
        fig, ax = plt.subplots(figsize=(7, 4))
        ax.plot(c[key], c["plume_error"], lw=1.2)
        _thresholds(ax)
        ax.set(title=f"{name}: plume error over {label.split(' (')[0]}", xlabel=label,
               ylabel="plume error (NRMSE, unitless)", ylim=(0, max(1.05, float(c['plume_error'].max(initial=1)))))
        ax.grid(alpha=0.3)
        written.append(_save(fig, out / f"error_vs_{stem}.png"))
    fig, ax = plt.subplots(figsize=(7, 4))
    for kind, label in (("ugv", "rovers"), ("uav", "drones")):
        t, d = _fleet_distance(run, kind)
        ax.step(t, d, where="post", label=f"{label} (all)")
    ax.set(title=f"{name}: distance travelled", xlabel="mission time (s)", ylabel="distance (m)")
    ax.legend()
    ax.grid(alpha=0.3)
    written.append(_save(fig, out / "distance_vs_time.png"))
    if "estimate" in run and "truth" in run:
        written += _plot_volumes(plt, run, out)
    return written


def _plot_volumes(plt, run, out) -> list[Path]:
    est, truth = run["estimate"], run["truth"]
    nz, ny, nx = truth.shape
    # the centre of mass, not the maximum: a flat-topped plume's first maximum is its edge
    centre = centre_of_mass(truth)
    vmax = float(np.nanmax(truth)) or 1.0
    fig, axes = plt.subplots(2, 3, figsize=(12, 7), constrained_layout=True)
    cuts = (("x", lambda g: g[:, :, centre[2]], "y (voxel)", "z (voxel)"),
            ("y", lambda g: g[:, centre[1], :], "x (voxel)", "z (voxel)"),
            ("z", lambda g: g[centre[0], :, :], "x (voxel)", "y (voxel)"))
    for col, (axis, cut, xl, yl) in enumerate(cuts):
        index = {"x": centre[2], "y": centre[1], "z": centre[0]}[axis]
        for row, (grid, what) in enumerate(((est, "estimate"), (truth, "truth"))):
            ax = axes[row, col]
            im = ax.imshow(cut(grid), origin="lower", cmap="viridis", vmin=0, vmax=vmax)
            ax.set(title=f"{what}, {axis} = {index}", xlabel=xl, ylabel=yl)
    fig.colorbar(im, ax=axes, label=f"concentration ({CONCENTRATION_UNIT} above background)", shrink=0.8)
    fig.suptitle(f"{run['name']}: slices through the true plume's centre of mass "
                 f"(voxel x = {centre[2]}, y = {centre[1]}, z = {centre[0]})")
    written = [_save(fig, out / "slices.png")]
    fig = plt.figure(figsize=(12, 5.5))
    for i, (grid, what) in enumerate(((est, "estimate"), (truth, "truth"))):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        z, y, x = np.nonzero(np.nan_to_num(grid) > 0.1 * vmax)
        v = grid[z, y, x]
        sc = ax.scatter(x + 0.5, y + 0.5, z + 0.5, c=v, cmap="viridis", vmin=0, vmax=vmax, s=12, alpha=0.6)
        ax.set(title=f"{what} (voxels > {0.1 * vmax:.2g})", xlabel="x (m)", ylabel="y (m)", zlabel="z (m)",
               xlim=(0, nx), ylim=(0, ny), zlim=(0, nz))
    fig.colorbar(sc, ax=fig.axes, label=f"concentration ({CONCENTRATION_UNIT} above background)", shrink=0.7)
    fig.suptitle(f"{run['name']}: estimate next to truth")
    written.append(_save(fig, out / "estimate_3d.png"))
    return written


def plot_comparison(runs: list[dict], out: Path) -> list[Path]:
    plt = pyplot()
    out.mkdir(parents=True, exist_ok=True)
    written = []
    labels = run_labels(runs)
    for key, stem, label in _ERROR_AXES:
        fig, ax = plt.subplots(figsize=(8, 4.5))
        for r, name in zip(runs, labels):
            ax.plot(r["cols"][key], r["cols"]["plume_error"], lw=1.2, label=name)
        _thresholds(ax)
        spans = [float(np.nanmax(r["cols"][key])) for r in runs if r["rows"]]
        logx = bool(spans) and min(spans) > 0 and max(spans) / min(spans) > 10
        if logx:
            ax.set_xscale("log")
        ax.set(title=f"plume error over {label.split(' (')[0]}", xlabel=label + (", log scale" if logx else ""),
               ylabel="plume error (NRMSE, unitless)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        written.append(_save(fig, out / f"error_vs_{stem}.png"))
    return written


def error_at(run: dict, times_s: np.ndarray) -> np.ndarray:
    """A run's plume error at each mission time (k,), s: that of the last beam at or before
    it, 1 before the first (the estimate is zero until then)."""
    t, e = run["cols"]["time_s"], run["cols"]["plume_error"]
    order = np.argsort(t, kind="stable")
    t, e = t[order], e[order]
    at = np.searchsorted(t, times_s, side="right") - 1
    return np.where(at >= 0, e[np.maximum(at, 0)], 1.0)


def plot_method_bands(groups: dict[str, list[dict]], out: Path, log_time: bool = False) -> Path:
    """Plume error against mission time per method: the median over its runs (scenarios,
    seeds) and the range, min to max, shaded (``<out>/error_vs_time_by_method.png``).
    ``log_time``: a logarithmic time axis, from one minute (methods minutes and hours apart)."""
    plt = pyplot()
    out.mkdir(parents=True, exist_ok=True)
    end = max((float(np.nanmax(r["cols"]["time_s"])) for rs in groups.values() for r in rs if r["rows"]),
              default=1.0)
    grid = np.geomspace(60.0, max(end, 120.0), 400) if log_time else np.linspace(0.0, end, 400)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for label, runs in groups.items():
        curves = np.array([error_at(r, grid) for r in runs if r["rows"]])
        if not len(curves):
            continue
        line, = ax.plot(grid / 60.0, np.median(curves, axis=0), lw=1.5, label=f"{label} (median of {len(curves)})")
        ax.fill_between(grid / 60.0, curves.min(axis=0), curves.max(axis=0), color=line.get_color(), alpha=0.15)
    _thresholds(ax)
    ax.set(title="plume error over mission time: median and range per method", xlabel="mission time (min)",
           ylabel="plume error (NRMSE, unitless)", ylim=(0, 1.05), xscale="log" if log_time else "linear")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, out / "error_vs_time_by_method.png")


def scale_figure(table: list[dict], title: str):
    """``swarm scale``'s figure: time to each plume error, and the scaling efficiency, over
    N. Axes: (time, efficiency); the efficiency axis from 0 to past its largest point
    (above 1 where N vehicles did better than N times one)."""
    plt = pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    ns = [r["N"] for r in table]
    for k in ("0.5", "0.37", "0.3"):
        ys = [r[f"to_{k}_s"] for r in table]
        a.plot([n for n, y in zip(ns, ys) if y is not None], [y for y in ys if y is not None], "o-",
               label=f"plume error {k}")
    a.set(title=f"{title}: time to reach the error", xlabel="vehicles N (rovers = drones)",
          ylabel="mission time (s)")
    a.legend()
    a.grid(alpha=0.3)
    pts = [(n, e) for n, e in zip(ns, (r["efficiency"] for r in table)) if e is not None]
    b.plot([n for n, _ in pts], [e for _, e in pts], "o-")
    b.axhline(1.0, color="grey", lw=0.6, ls=":")
    top = max([1.0, *(e for _, e in pts)])
    b.set(title="scaling efficiency T(1) / (N T(N)) at 0.37", xlabel="vehicles N", ylabel="efficiency (unitless)",
          ylim=(0, 1.1 * top))
    b.grid(alpha=0.3)
    fig.tight_layout()
    return fig, (a, b)


def plot_scale(table: list[dict], path: Path, title: str) -> Path:
    """Write :func:`scale_figure` to ``path``."""
    return _save(scale_figure(table, title)[0], path)


def write_table(rows: list[dict], cols: list[str], stem: Path, cell=str) -> str:
    """``<stem>.csv`` and ``<stem>.md`` (a Markdown table, each value through ``cell``)
    from ``rows``; returns the Markdown."""
    with open(stem.with_suffix(".csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(cell(r.get(c)) for c in cols) + " |" for r in rows]
    md = "\n".join(lines) + "\n"
    stem.with_suffix(".md").write_text(md)
    return md


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=100)
    pyplot().close(fig)
    return path
