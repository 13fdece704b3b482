"""When the beams first crossed each part of the plume: a run's plume split into its
connected parts, and for each the time of its first and tenth crossing beam.

    python bench/sources.py runs/heldout2-study/runs/*H31*      # one or more run folders

A part is a connected region (faces touching) of the true plume above ``--above`` of its peak
(default 0.1), kept if it holds at least 2 % of the plume; parts are listed by mass. A part
no beam crosses cannot be mapped, so where a part is first crossed late the time to 0.37
waits for it (docs/results.md, session 16: the second sphere of the thesis' doubles is
first crossed after 10-13 minutes). Needs the run folder's config.yaml, truth.npy and
beams.csv (`swarm sim` and `swarm study` write them).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from swarm.beams import beam_rows  # noqa: E402
from swarm.build import build  # noqa: E402
from swarm.config import load_mission_config  # noqa: E402
from swarm.errors import InputError  # noqa: E402
from swarm.runlog import read_beams  # noqa: E402

MIN_SHARE = 0.02
"""Parts holding less of the plume's mass than this are left out."""


def parts(run: Path, above: float) -> tuple[float | None, list[dict]]:
    """The run's time to 0.37, minutes (None: not reached), and its plume's parts, largest
    first: each with its share of the mass, its peak (ppm), and the minutes to its first
    and tenth crossing beam (None: never crossed), and how many beams crossed it."""
    from scipy import ndimage

    for name in ("config.yaml", "truth.npy", "beams.csv"):
        if not (run / name).is_file():
            raise InputError(f"{run}: no {name}, expected a run folder of swarm sim or swarm study")
    cfg = load_mission_config(run / "config.yaml", [])
    world = build(cfg).world
    grid = np.nan_to_num(np.load(run / "truth.npy"))
    truth = grid.reshape(-1)[world.voxel_of_state]
    rows = read_beams(run / "beams.csv")
    if not rows:
        return None, []
    ends = [np.array([[float(r[f"{k}_{c}"]) for c in "xyz"] for r in rows]) for k in ("ugv", "uav")]
    minutes = np.array([float(r["time_s"]) for r in rows]) / 60.0
    error = np.array([float(r["plume_error"]) for r in rows])
    crossing = beam_rows(world, *ends, cfg.reconstruction.traversal, cfg.sensor.beam_range_m).rows.tocsc()
    labels, n = ndimage.label(grid > above * grid.max())
    label_of_state = labels.reshape(-1)[world.voxel_of_state]
    out = []
    for k in range(1, n + 1):
        voxels = np.flatnonzero(label_of_state == k)
        share = float(truth[voxels].sum() / truth.sum())
        if share < MIN_SHARE:
            continue
        hits = np.flatnonzero(np.asarray(crossing[:, voxels].sum(axis=1)).ravel() > 0)
        out.append({"share": share, "peak": float(truth[voxels].max()),
                    "first": float(minutes[hits[0]]) if len(hits) else None,
                    "tenth": float(minutes[hits[min(9, len(hits) - 1)]]) if len(hits) else None,
                    "beams": len(hits)})
    reached = np.flatnonzero(error <= 0.37)
    return (float(minutes[reached[0]]) if len(reached) else None), sorted(out, key=lambda p: -p["share"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", type=Path, nargs="+", help="run folders (with config.yaml, truth.npy, beams.csv)")
    ap.add_argument("--above", type=float, default=0.1, help="a part's floor, as a fraction of the peak (0.1)")
    args = ap.parse_args(argv)
    if not 0 < args.above < 1:
        print(f"sources: --above {args.above}: expected a fraction between 0 and 1", file=sys.stderr)
        return 2
    try:
        results = [(run, *parts(run, args.above)) for run in args.runs]
    except InputError as exc:
        print(f"sources: {exc}", file=sys.stderr)
        return 2
    fmt = lambda m: "never" if m is None else f"{m:.1f} min"  # noqa: E731
    print("| run | to 0.37 | part | share of the mass | peak | first crossed | tenth | beams |")
    print("|---|---|---|---|---|---|---|---|")
    for run, t37, found in results:
        for i, p in enumerate(found):
            print(f"| {run.name if i == 0 else ''} | {fmt(t37) if i == 0 else ''} | {i + 1} | {p['share']:.2f} | "
                  f"{p['peak']:.0f} ppm | {fmt(p['first'])} | {fmt(p['tenth'])} | {p['beams']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
