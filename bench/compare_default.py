"""The default method before and after a change, scenario by scenario, from two study folders.

    python bench/compare_default.py --before runs/methods runs/heldout --after runs/new [--method info]

Reads the runs of one method (``--method``, as bench/methods_table.py names methods) in the
folders of each side, pairs them by scenario, and prints Markdown: per scenario the time to 0.37 and to 0.1
and the error after one hour, before and after; then the medians and how many scenarios got
faster or slower; then the error at fixed mission times (``--at``) over the scenarios: median,
90th percentile, largest, and how many maps are still above 0.37. A threshold not reached
within a run counts its budget ("not in 1 h").
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from methods_table import error_after, fmt_t, load, not_a_study, pooled_time  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--before", type=Path, nargs="+", required=True,
                    help="study output folders (with runs/) before the change")
    ap.add_argument("--after", type=Path, nargs="+", required=True, help="study output folders after the change")
    ap.add_argument("--method", default="info", help="the method compared (default: info)")
    ap.add_argument("--at", type=float, nargs="+", default=[5, 10, 20, 30, 60], metavar="MIN",
                    help="mission times, minutes, for the table of the error then (default: 5 10 20 30 60)")
    args = ap.parse_args(argv)
    if any(not_a_study(folder, "compare_default") for folder in args.before + args.after):
        return 2
    sides = [{s: r for f in folders for (s, m), r in load(f)[0].items() if m == args.method}
             for folders in (args.before, args.after)]
    common = sorted(set(sides[0]) & set(sides[1]))
    if not common:
        print(f"compare_default: no scenario has runs of {args.method!r} in both folders", file=sys.stderr)
        return 2
    print("| scenario | to 0.37 before | after | to 0.1 before | after | error after 1 h before | after |")
    print("|---|---|---|---|---|---|---|")
    figures = []
    for scen in common:
        b, a = sides[0][scen], sides[1][scen]
        t = [pooled_time(r, thr) for thr in ("0.37", "0.1") for r in (b, a)]
        e = [error_after(r, 3600) for r in (b, a)]
        figures.append([t[0][0], t[1][0], t[2][0], t[3][0], e[0], e[1]])
        print(f"| {scen} | " + " | ".join(fmt_t(*x) for x in t) + f" | {e[0]:.3f} | {e[1]:.3f} |")
    f = np.array(figures)
    print(f"\n{len(common)} scenarios. Medians: to 0.37 {np.median(f[:, 0]) / 60:.1f} -> {np.median(f[:, 1]) / 60:.1f} min,"
          f" to 0.1 {np.median(f[:, 2]) / 60:.1f} -> {np.median(f[:, 3]) / 60:.1f} min,"
          f" error after 1 h {np.median(f[:, 4]):.3f} -> {np.median(f[:, 5]):.3f}"
          f" (largest {f[:, 4].max():.3f} -> {f[:, 5].max():.3f}).")
    print(f"To 0.37 faster in {int(np.sum(f[:, 1] < f[:, 0]))}, slower in {int(np.sum(f[:, 1] > f[:, 0]))};"
          f" error after 1 h lower in {int(np.sum(f[:, 5] < f[:, 4]))}, higher in {int(np.sum(f[:, 5] > f[:, 4]))}.")
    print("\n| after | median before -> after | p90 | largest | maps above 0.37 |\n|---|---|---|---|---|")
    for minutes in args.at:
        b, a = (np.array([error_after(side[scen], 60 * minutes) for scen in common]) for side in sides)
        print(f"| {minutes:g} min | {np.median(b):.3f} -> {np.median(a):.3f} | {np.percentile(b, 90):.3f} -> "
              f"{np.percentile(a, 90):.3f} | {b.max():.3f} -> {a.max():.3f} | {int(np.sum(b > 0.37))} -> "
              f"{int(np.sum(a > 0.37))} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
