"""How honest the posterior std is: the 2-std band over all voxels and over the plume's.

    python bench/coverage_table.py runs/methods-noisy [runs/methods ...]

Reads every run folder of a study that kept ``estimate.npy``, ``std.npy`` and ``truth.npy``
(the smooth estimate's runs), and prints one Markdown row per study: the median and range
over its runs of ``coverage_2std`` (all voxels), the same over the voxels holding gas (truth
above ``swarm.tally.PLUME_VOXEL`` of its peak, as ``coverage_2std_plume``), and the RMS of the
z-score ``(estimate - truth) / std`` over those voxels (1.0 for a calibrated std). ``--runs``
also prints one line per run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from methods_table import not_a_study  # noqa: E402
from swarm.tally import coverage_2std, plume_voxels  # noqa: E402


def run_figures(folder: Path) -> tuple[str, float, float, float] | None:
    """(scenario, coverage over all voxels, over the plume's, z RMS in the plume), or None
    for a run folder without the three arrays."""
    try:
        e, s, t = (np.load(folder / f"{n}.npy") for n in ("estimate", "std", "truth"))
    except FileNotFoundError:
        return None
    every, plume_share = coverage_2std(e, t, s)        # NaN in the arrays: inside obstacles
    plume = plume_voxels(t) & np.isfinite(e) & np.isfinite(s)
    z = (e - t)[plume] / s[plume]
    scenario = json.loads((folder / "summary.json").read_text())["scenario"]
    return scenario, every, plume_share, float(np.sqrt(np.mean(z ** 2)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("studies", nargs="+", type=Path, help="study output folders (with runs/)")
    ap.add_argument("--runs", action="store_true", help="also print one line per run")
    args = ap.parse_args(argv)
    print("| study | runs | coverage_2std | coverage_2std_plume | z RMS in the plume |")
    print("|---|---|---|---|---|")
    for study in args.studies:
        if not_a_study(study, "coverage_table"):
            return 2
        rows = [r for r in map(run_figures, sorted((study / "runs").iterdir())) if r is not None]
        if args.runs:
            for r in rows:
                print(f"<!-- {r[0]}: all {r[1]:.3f}, plume {r[2]:.3f}, z RMS {r[3]:.2f} -->")
        if not rows:
            print(f"| {study} | 0 | | | |")
            continue
        a = np.array([r[1:] for r in rows])
        cells = [f"{np.median(c):.3f} ({c.min():.3f}-{c.max():.3f})" for c in a.T[:2]]
        z = a[:, 2]
        print(f"| {study} | {len(rows)} | {cells[0]} | {cells[1]} | {np.median(z):.2f} ({z.min():.2f}-{z.max():.2f}) |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
