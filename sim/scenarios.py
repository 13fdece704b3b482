"""The thesis' 5 environments and 5 plumes (docs/method.md §2) and 3 leak plumes, generated
deterministically.

Maps (20 m x 20 m, 200 x 200 px at 0.1 m/px, gray / 10 = height in m):

* every map has a border 0.1 m wide and 0.5 m tall that keeps the rover inside;
* small obstacle: 1 m x 1 m, 5 m tall (the drone may fly over it);
* tall obstacle: 2 m x 2 m, 10 m tall (both vehicles go around it);
* ``M<small>-<tall>``: M0-0 (border only), M1-1, M0-2, M2-0, M2-2. The obstacles stand on
  whole voxels around the centre of the area, where they shadow the centred plume.
  Positions (x range, y range in m, mission frame): small S1 [5,6]x[9,10], S2 [14,15]x[10,11];
  tall T1 [9,11]x[3,5], T2 [9,11]x[15,17].

Plumes (unitless concentration, 0 = no gas), stored [z, y, x] at 1 m cells:

* centred: sphere of 8 m diameter, concentration 1, centred in the area (10, 10, 5);
* side: the same sphere in the corner farthest from the rovers' start, centre (16, 16, 5);
* double: two spheres in opposite corners, (4, 4, 5) and (16, 16, 5);
* layered: the centred sphere with an outer 2 m shell of 0.5 around a core of 1;
* layered_double: two layered spheres in opposite corners.

A voxel belongs to a sphere when its centre lies within the radius.

Leak plumes (not the thesis'; sim/leaks.py has the model, sources and winds): leak_unstable,
leak_neutral and leak_stable, Gaussian plumes of a point leak near the ground, peak 1.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.leaks import LEAKS, leak_plume
from swarm.config import MAPS, PLUMES
from swarm.world import MAP_PIXEL_M, image_from_heights

AREA_M = (20.0, 20.0, 10.0)
BORDER_M = (0.1, 0.5)
SMALL = {"S1": (5, 9), "S2": (14, 10)}
TALL = {"T1": (9, 3), "T2": (9, 15)}
_SMALL_M, _TALL_M = (1.0, 5.0), (2.0, 10.0)
_LAYOUT = {"M0-0": [], "M1-1": ["S1", "T1"], "M0-2": ["T1", "T2"], "M2-0": ["S1", "S2"],
           "M2-2": ["S1", "S2", "T1", "T2"]}
RADIUS_M = 4.0
CENTRE, FAR, NEAR = (10.0, 10.0, 5.0), (16.0, 16.0, 5.0), (4.0, 4.0, 5.0)


def bordered_area() -> np.ndarray:
    """Obstacle heights (200, 200) in metres, row 0 = south: the area with its border wall
    (BORDER_M) and nothing else, what every map starts from."""
    nx, ny = (int(round(a / MAP_PIXEL_M)) for a in AREA_M[:2])
    h = np.zeros((ny, nx))
    b = int(round(BORDER_M[0] / MAP_PIXEL_M))
    h[:b, :] = h[-b:, :] = h[:, :b] = h[:, -b:] = BORDER_M[1]
    return h


def map_heights(name: str) -> np.ndarray:
    """Obstacle heights (200, 200) in metres, row 0 = south, for a thesis map name."""
    h = bordered_area()
    for key in _LAYOUT[name]:
        (x, y), (edge, height) = (SMALL[key], _SMALL_M) if key in SMALL else (TALL[key], _TALL_M)
        i0, j0 = int(round(y / MAP_PIXEL_M)), int(round(x / MAP_PIXEL_M))
        n = int(round(edge / MAP_PIXEL_M))
        h[i0:i0 + n, j0:j0 + n] = height
    return h


def _ball(centre, shape, cell_m, radius):
    nz, ny, nx = shape
    z, y, x = np.meshgrid(*[(np.arange(n) + 0.5) * cell_m for n in (nz, ny, nx)], indexing="ij")
    return np.sqrt((x - centre[0]) ** 2 + (y - centre[1]) ** 2 + (z - centre[2]) ** 2) <= radius + 1e-9


def plume(name: str, cell_m: float = 1.0) -> np.ndarray:
    """Ground-truth concentration [z, y, x] on cubic cells of ``cell_m`` over the thesis area."""
    shape = tuple(int(round(a / cell_m)) for a in AREA_M[::-1])
    if name in LEAKS:
        return leak_plume(name, shape, cell_m)
    centres = {"centred": [CENTRE], "side": [FAR], "double": [NEAR, FAR],
               "layered": [CENTRE], "layered_double": [NEAR, FAR]}[name]
    out = np.zeros(shape)
    for c in centres:
        if name.startswith("layered"):
            out[_ball(c, shape, cell_m, RADIUS_M)] = 0.5
            out[_ball(c, shape, cell_m, RADIUS_M - 2.0)] = 1.0
        else:
            out[_ball(c, shape, cell_m, RADIUS_M)] = 1.0
    return out


def generate(out_dir: Path) -> list[Path]:
    """Write maps/<name>.png and plumes/<name>.npy; returns the files written."""
    from PIL import Image

    written = []
    (out_dir / "maps").mkdir(parents=True, exist_ok=True)
    (out_dir / "plumes").mkdir(parents=True, exist_ok=True)
    for name in MAPS:
        path = out_dir / "maps" / f"{name}.png"
        Image.fromarray(image_from_heights(map_heights(name)), mode="L").save(path)
        written.append(path)
    for name in PLUMES:
        path = out_dir / "plumes" / f"{name}.npy"
        np.save(path, plume(name))
        written.append(path)
    return written
