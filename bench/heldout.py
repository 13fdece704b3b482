"""Held-out scenarios: random maps and plumes that no method was developed on, and a
methods study over them.

    python bench/heldout.py runs/heldout --seeds 1-16      # writes maps/, plumes/, scenarios.md, study.yaml
    swarm study runs/heldout/study.yaml --out runs/heldout/study
    python bench/methods_table.py runs/heldout/study

Each seed draws one map and one plume from the distributions below, fixed before any run
was made (nothing in them was chosen by looking at a result):

- map: the thesis area (20 m x 20 m, its 0.5 m border ring) with 0-4 box obstacles, each
  1-4 m by 1-4 m and 1-10 m tall, anywhere;
- plume, one of two kinds by a fair coin:
  - leaks: 1-3 Gaussian point leaks (sim.leaks' model, ground reflection included), each
    of a Pasquill class A-F, 1-6 m/s of wind toward any direction, the source anywhere in
    the area at 0.2-3 m, emissions in a ratio of 0.3-1;
  - puffs: 1-3 Gaussian puffs, centres 2-18 m across and 1-8 m up, spreads 1-4 m across
    and 0.7-3 m up, turned about the vertical, amplitudes 0.3-1.

Plumes are stored as the shipped ones are: cell averages (leaks) or centre values (puffs)
on 1 m cells, peak 1, below 1e-3 of it zero, 6 decimals. A plume with no gas in a free voxel
is drawn again.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sim.leaks import DECIMALS, FLOOR, Leak, cell_average  # noqa: E402
from sim.scenarios import AREA_M, bordered_area  # noqa: E402
from swarm.world import MAP_PIXEL_M, image_from_heights  # noqa: E402

SHAPE = tuple(int(round(a)) for a in AREA_M[::-1])   # (z, y, x) at 1 m
CLASSES = "ABCDEF"

STUDY = """# Held-out scenarios (bench/heldout.py): the default against the thesis' methods at c = 30, one
# pair, no noise. The default gets one hour, the thesis' methods three (they are cheap to run,
# and slower to map): "to 0.37" counts a method's whole budget where it never got there.
name: heldout
base: {base}
set: {{beams: 100000}}
list:
  - {{strategy.kind: info, max_mission_time_s: 3600}}
  - {{strategy.kind: best_beam, reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, cost.c: 30, max_mission_time_s: 10800}}
  - {{strategy.kind: pattern, strategy.patterns: [hourglass_9_4_4], reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, cost.c: 30, max_mission_time_s: 10800}}
  - {{strategy.kind: pattern, strategy.patterns: [cube_9_8_8], reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, cost.c: 30, max_mission_time_s: 10800}}
  - {{strategy.kind: random, reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, seed: 1, max_mission_time_s: 10800}}
grid:
  scenario: [{scenarios}]
"""


def random_map(rng: np.random.Generator) -> tuple[np.ndarray, list[str]]:
    """Obstacle heights (200, 200), m, row 0 = south, and a description per obstacle."""
    h = bordered_area()
    boxes = []
    for _ in range(int(rng.integers(0, 5))):
        w, d = rng.uniform(1.0, 4.0, 2)
        x, y = rng.uniform(0.0, AREA_M[0] - w), rng.uniform(0.0, AREA_M[1] - d)
        tall = round(float(rng.uniform(1.0, 10.0)), 1)
        j0, i0 = int(round(x / MAP_PIXEL_M)), int(round(y / MAP_PIXEL_M))
        h[i0:i0 + int(round(d / MAP_PIXEL_M)), j0:j0 + int(round(w / MAP_PIXEL_M))] = tall
        boxes.append(f"{w:.1f} x {d:.1f} x {tall:.1f} m at ({x:.1f}, {y:.1f})")
    return h, boxes


def random_plume(rng: np.random.Generator) -> tuple[np.ndarray, str]:
    """A plume [z, y, x] at 1 m, peak 1, and its description."""
    k = int(rng.integers(1, 4))
    out = np.zeros(SHAPE)
    parts = []
    if rng.random() < 0.5:
        for _ in range(k):
            leak = Leak((float(rng.uniform(0, AREA_M[0])), float(rng.uniform(0, AREA_M[1])),
                         float(rng.uniform(0.2, 3.0))), float(rng.uniform(0, 360)),
                        float(rng.uniform(1.0, 6.0)), CLASSES[int(rng.integers(0, 6))])
            q = rng.uniform(0.3, 1.0)
            out += q * cell_average(leak, SHAPE, 1.0)
            parts.append(f"leak class {leak.stability}, {leak.wind_mps:.1f} m/s toward {leak.toward_deg:.0f} deg, "
                         f"source ({leak.source_m[0]:.1f}, {leak.source_m[1]:.1f}, {leak.source_m[2]:.1f}), Q {q:.2f}")
    else:
        z, y, x = np.meshgrid(*[np.arange(n) + 0.5 for n in SHAPE], indexing="ij")
        for _ in range(k):
            c = (rng.uniform(2, 18), rng.uniform(2, 18), rng.uniform(1, 8))
            sxy, sz = rng.uniform(1.0, 4.0, 2), rng.uniform(0.7, 3.0)
            th, a = rng.uniform(0, math.pi), rng.uniform(0.3, 1.0)
            u = math.cos(th) * (x - c[0]) + math.sin(th) * (y - c[1])
            v = -math.sin(th) * (x - c[0]) + math.cos(th) * (y - c[1])
            out += a * np.exp(-0.5 * ((u / sxy[0]) ** 2 + (v / sxy[1]) ** 2 + ((z - c[2]) / sz) ** 2))
            parts.append(f"puff at ({c[0]:.1f}, {c[1]:.1f}, {c[2]:.1f}), spreads {sxy[0]:.1f} / {sxy[1]:.1f} / "
                         f"{sz:.1f} m, amplitude {a:.2f}")
    out = out / out.max()
    out[out < FLOOR] = 0.0
    return np.round(out, DECIMALS), "; ".join(parts)


def seeds_of(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def main() -> int:
    from PIL import Image

    from swarm.world import heights_from_image

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path, help="folder for maps/, plumes/, scenarios.md and study.yaml")
    ap.add_argument("--seeds", default="1-16", help="seeds, e.g. 1-16 (default)")
    args = ap.parse_args()
    (args.out / "maps").mkdir(parents=True, exist_ok=True)
    (args.out / "plumes").mkdir(parents=True, exist_ok=True)
    lines = ["| seed | obstacles | plume |", "|---|---|---|"]
    scenarios = []
    for seed in seeds_of(args.seeds):
        rng = np.random.default_rng([seed, 2026])
        heights, boxes = random_map(rng)
        free = heights_from_image(image_from_heights(heights)) == 0   # (200, 200) ground pixels
        while True:
            plume, what = random_plume(rng)
            # gas in some voxel over free ground (a coarse check: the build's own one is exact)
            cells = free.reshape(SHAPE[1], 10, SHAPE[2], 10).all(axis=(1, 3))
            if np.any(plume[:, cells] > 0):
                break
        name = f"H{seed:02d}"
        Image.fromarray(image_from_heights(heights), mode="L").save(args.out / "maps" / f"{name}.png")
        np.save(args.out / "plumes" / f"{name}.npy", plume)
        scenarios.append(f"{{map: {(args.out / 'maps' / f'{name}.png').resolve()}, "
                         f"plume: {(args.out / 'plumes' / f'{name}.npy').resolve()}}}")
        lines.append(f"| {seed} | {'; '.join(boxes) or 'none'} | {what} |")
    (args.out / "scenarios.md").write_text("\n".join(lines) + "\n")
    (args.out / "study.yaml").write_text(STUDY.format(base=REPO / "configs/sim/info.yaml",
                                                      scenarios=", ".join(scenarios)))
    print("\n".join(lines))
    print(f"\nwrote {args.out}/maps, plumes, scenarios.md, study.yaml")
    return 0


if __name__ == "__main__":
    sys.exit(main())
