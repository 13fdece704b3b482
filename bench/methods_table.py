"""Tables of a methods study: each method's times to the plume-error thresholds and its
error after 1 h and at the end, per scenario and over scenarios, and the default against
the best thesis method.

    python bench/methods_table.py runs/methods          # a folder of swarm study configs/studies/methods.yaml

Reads each run folder's config.yaml, summary.json and beams.csv (a failed run, or one still
to run, is left out and counted). A method is named by its strategy (info, with or without
sweeps; best beam; each pattern; random, whose seeds are pooled: the median over them).
"ratio" is info's time to 0.37 over the best thesis method's (random, the patterns, best
beam), counting a method's whole budget where it never got there, as issue 16's targets
do; it is then marked "at most". Prints Markdown (figures for docs/results.md).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from swarm.report import error_at, load_run, plot_method_bands  # noqa: E402

THRESHOLDS = ("0.5", "0.37", "0.3", "0.2", "0.1")
THESIS_SCENARIO_PLUMES = ("centred", "side", "double", "layered", "layered_double")


def method_of(cfg: dict) -> str:
    s = cfg["strategy"]
    if s["kind"] == "info":
        return "info" if s.get("sweep", True) else "info, no sweeps"
    if s["kind"] == "pattern":
        return f"{s['patterns'][0]}, c = {cfg['cost']['c']:g}"
    if s["kind"] == "best_beam":
        return f"best beam, c = {cfg['cost']['c']:g}"
    return s["kind"]


def noise_of(cfg: dict) -> str:
    """A scenario's noise, as a suffix of its name ("" without)."""
    rel, std = cfg["sensor"].get("noise_rel", 0.0), cfg["sensor"].get("noise_std", 0.0)
    return (f", noise {100 * rel:g} %" if rel else "") + (f", noise {std:g} ppm·m" if std else "")


def not_a_study(folder: Path, tool: str) -> bool:
    """True, after one line on stderr naming ``folder``, if it is not a `swarm study` output
    folder (one with runs/)."""
    if (folder / "runs").is_dir():
        return False
    print(f"{tool}: {folder} has no runs/ folder; expected a `swarm study` output folder", file=sys.stderr)
    return True


def load(study: Path) -> tuple[dict, int]:
    """{(scenario, method): [run, ...]} over the finished runs, and how many were left out."""
    out, missing = {}, 0
    for d in sorted((study / "runs").iterdir()):
        if not d.is_dir() or d.name.startswith("."):
            continue
        s_path = d / "summary.json"
        s = json.loads(s_path.read_text()) if s_path.exists() else {}
        if not s or "failed" in s:
            missing += 1
            continue
        cfg = yaml.safe_load((d / "config.yaml").read_text())
        scen = f"{Path(cfg['scenario']['map']).stem}/{Path(cfg['scenario']['plume']).stem}{noise_of(cfg)}"
        out.setdefault((scen, method_of(cfg)), []).append(load_run(d))
    return out, missing


def budget_s(run: dict) -> float:
    return float(run["config"].get("max_mission_time_s") or run["summary"]["mission_time_s"])


def time_to(run: dict, thr: str) -> tuple[float, bool]:
    """Seconds to the threshold, and whether it was reached (else the budget)."""
    t = run["summary"].get("time_to_error_s", {}).get(thr)
    return (float(t), True) if t is not None else (budget_s(run), False)


def pooled_time(runs: list[dict], thr: str) -> tuple[float, bool]:
    """Median over a method's runs (seeds) of the time to thr; reached if the median run reached it."""
    ts = sorted(time_to(r, thr) for r in runs)
    return ts[(len(ts) - 1) // 2] if len(ts) % 2 else ts[len(ts) // 2 - 1]


def error_after(runs: list[dict], seconds: float) -> float:
    return float(np.median([error_at(r, np.array([seconds]))[0] for r in runs]))


def fmt_t(t: float, reached: bool) -> str:
    if not reached:
        return f"not in {t / 3600:.0f} h"
    return f"{t / 60:.1f} min" if t < 3600 else f"{t / 3600:.2f} h"


def over_scenarios(runs: dict, scenarios: list[str], methods: list[str], label: str) -> None:
    print(f"\nOver the scenarios, {label} (median, with the range; a threshold not reached counts the budget):\n")
    print("| method | runs | " + " | ".join(f"to {t}" for t in THRESHOLDS)
          + " | reached 0.37 | error after 1 h | at the end |")
    print("|---" * (len(THRESHOLDS) + 5) + "|")
    for m in methods:
        per = [runs[(s, m)] for s in scenarios if (s, m) in runs]
        if not per:
            continue
        cells = []
        for thr in THRESHOLDS:
            ts = [pooled_time(rs, thr) for rs in per]
            med = float(np.median([t for t, _ in ts]))
            reached = sum(ok for _, ok in ts)
            cells.append(f"{fmt_t(med, True) if reached * 2 > len(ts) else 'not reached'} ({reached}/{len(ts)})")
        r037 = sum(pooled_time(rs, "0.37")[1] for rs in per)
        e1 = [error_after(rs, 3600) for rs in per]
        ee = [error_after(rs, budget_s(rs[0])) for rs in per]
        print(f"| {m} | {sum(len(rs) for rs in per)} | " + " | ".join(cells)
              + f" | {r037}/{len(per)} | {np.median(e1):.3f} ({min(e1):.3f}-{max(e1):.3f})"
              + f" | {np.median(ee):.3f} ({min(ee):.3f}-{max(ee):.3f}) |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("study", type=Path, help="a swarm study output folder (with runs/)")
    ap.add_argument("--default", default="info", help="the method compared with the thesis' (default: info)")
    args = ap.parse_args()
    if not_a_study(args.study, "methods_table"):
        return 2
    runs, missing = load(args.study)
    scenarios = sorted({s for s, _ in runs})
    methods = sorted({m for _, m in runs}, key=lambda m: (not m.startswith("info"), m))
    thesis = [m for m in methods if not m.startswith("info")]
    print(f"{len(scenarios)} scenarios, {sum(len(v) for v in runs.values())} runs"
          f" ({missing} failed or not finished, left out)\n")

    print("| scenario | " + " | ".join(f"{m}: to 0.37" for m in methods)
          + " | best thesis method | ratio | " + f"{args.default}: error after 1 h | at the end | coverage (2 std) |")
    print("|---" * (len(methods) + 6) + "|")
    ratios = {}
    for scen in scenarios:
        cells, best = [], None
        for m in methods:
            rs = runs.get((scen, m))
            if not rs:
                cells.append("")
                continue
            t, ok = pooled_time(rs, "0.37")
            cells.append(fmt_t(t, ok))
            if m in thesis and (best is None or t < best[1]):
                best = (m, t, ok)
        d = runs.get((scen, args.default))
        if d and best:
            t, ok = pooled_time(d, "0.37")
            if not ok and not best[2]:
                ratio = "neither reached 0.37"    # budgets apart: no ratio to speak of
            else:
                ratios[scen] = (t / best[1], not best[2])
                ratio = f"{t / best[1]:.3f}" + (" (at most)" if not best[2] else "" if ok else " (at least)")
            best_cell = best[0] if best[2] else "none in the budget"
            end = budget_s(d[0])
            cover = [r["summary"].get("coverage_2std") for r in d]
            cover = "" if None in cover else f"{np.median(cover):.3f}"
            errs = f"{error_after(d, 3600):.3f} | {error_after(d, end):.3f} | {cover}"
        else:
            ratio, best_cell, errs = "", "", " | | "
        print(f"| {scen} | " + " | ".join(cells) + f" | {best_cell} | {ratio} | {errs} |")

    levels = sorted({s.partition(",")[2] for s in scenarios})
    for level in levels:
        over_scenarios(runs, [s for s in scenarios if s.partition(",")[2] == level], methods,
                       level.strip() or "no added noise")

    def summary(label: str, keep) -> None:
        rs = [v for s, v in ratios.items() if keep(s)]
        if not rs:
            return
        vals = [r for r, _ in rs]
        print(f"- {label}: {len(rs)} scenarios with a ratio, median {np.median(vals):.3f}, largest {max(vals):.3f},"
              f" {args.default} slower in {sum(r > 1 for r in vals)}")

    png = plot_method_bands({m: [r for s in scenarios for r in runs.get((s, m), [])] for m in methods},
                            args.study / "methods_table", log_time=True)
    print(f"\nplot: {png} (random: its seeds pooled)")
    print(f"\n{args.default}'s time to 0.37 over the best thesis method's:\n")
    for level in levels:
        at = (lambda s, level=level: s.partition(",")[2] == level)
        name = f", {level.strip()}" if level else ""
        summary(f"all{name}", at)
        summary(f"the issue's 28 (the 25 thesis scenarios and the 3 leaks on M0-0){name}",
                lambda s, at=at: at(s) and (s.partition(",")[0].split("/")[1] in THESIS_SCENARIO_PLUMES
                                           or s.startswith("M0-0/")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
