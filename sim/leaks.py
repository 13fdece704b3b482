"""Leak plumes: the steady Gaussian plume of a continuous point source near the ground.

The thesis' plumes are spheres of constant gas. These three are what a leak looks like to
first order: a continuous point source at height H, a steady mean wind u along a horizontal
direction, spread that grows with the downwind distance x by stability class, and a ground
that reflects the gas (an image source at -H):

    C(x, y, z) / Q = 1 / (2 pi u sy sz) * exp(-y^2 / (2 sy^2))
                     * [exp(-(z - H)^2 / (2 sz^2)) + exp(-(z + H)^2 / (2 sz^2))]

for x > 0 and 0 upwind (the model has no along-wind diffusion); x is along the wind, y
across it, z up; C / Q in s m^-3. Obstacles do not deflect the plume; the voxels they fill
leave the state vector as for every plume.

Spread: Briggs (1973) open-country formulas, sy = a_y x (1 + 1e-4 x)^-1/2 and
sz = a_z x (1 + b_z x)^p_z with the coefficients of :data:`BRIGGS_RURAL`. They were fitted
to 100 m - 10 km; over this area's 1 - 35 m the correction factors are within 3 % of 1 and
the spread grows linearly with x, which is Taylor's short-time limit (sigma = sigma_v t),
so the classes keep their relative widths; take the absolute widths at these ranges as an
extrapolation.

Near the source the point-source formula is singular (sy, sz -> 0 as x -> 0). Two things
keep the voxel values honest rather than dependent on where a cell centre happens to fall:

* the leak is a small volume source, one voxel across (``source_size_m`` = 1 m, the smallest
  thing the map can resolve), treated as in EPA's ISC3 model by a virtual point source: an
  initial sy0 = sz0 = size / 4.3 (ISC3's volume source, not surface-based), reached at
  virtual distances x_y, x_z upwind, so the spread at downwind distance x is sy(x + x_y),
  sz(x + x_z); the virtual distances differ by class (``virtual_distances_m``: 1.45 / 1.94 m
  for B, 2.91 / 3.89 m for D, 5.82 / 14.6 m for F);
* a voxel holds the *cell average* of C, by the midpoint rule on ``SUB``^3 points per cell.
  Near the source the plume is narrower than a cell, so a voxel there holds the gas that
  crosses it, not the point value at its centre. ``SUB`` = 15 keeps every voxel of the
  three leaks within 0.2 % of the peak of a 33^3 average at 1 m cells; 3^3 is off by up to
  9 %, 7^3 by 1.4 % (the worst cells are those the upwind edge cuts through, where C jumps
  from 0 to its largest value, and those near the source, where sigma ~ 0.25 m).

Each plume is then divided by its largest voxel (unitless, peak 1, as the thesis' plumes;
``u`` and the emission rate only scale C and so drop out), values below 1e-3 become 0 so the
plume has a support, and values are rounded to 1e-6 so that regenerating the committed
files byte for byte does not depend on the last bit of the platform's ``exp``.

The three leaks (mission frame: x east, y north, z up, origin at the south-west corner;
"toward" is the direction the wind blows to, counter-clockwise from east; meteorology's
"from" is a bearing clockwise from north). "> 5 %" and "support" are the fractions of the
4000 voxels at 1 m above 5 % of the peak and above 0; "in area" is the share of the gas
within the downwind distance at which the centreline leaves the area that lies inside it
(the rest leaves through the sides or the top). For scale, a thesis sphere fills 0.07:

=============  =====  =====  ==================  ============  =====  =======  =======
plume          class  u m/s  source (x, y, H) m  toward, from  > 5 %  support  in area
=============  =====  =====  ==================  ============  =====  =======  =======
leak_unstable  B      2      (3.3, 4.6, 1.2)     35, 235 deg   0.061  0.266    0.95
leak_neutral   D      4      (16.4, 3.7, 0.7)    110, 160 deg  0.033  0.089    0.99
leak_stable    F      2      (2.6, 13.8, 0.6)    -15, 285 deg  0.019  0.041    0.99
=============  =====  =====  ==================  ============  =====  =======  =======

The sources stand clear of every map's obstacles (sim/scenarios.py) and of the border. The
winds stand at different angles to the grid (35, 20 and 15 degrees from the nearest axis)
and carry each plume across the area and out through its downwind edge, as a real plume
leaves any survey area; leak_neutral passes the east side of T2, leak_stable runs through
S2 (the plume ignores obstacles; their voxels are not in the state vector).

Meander (``scenario.wind``): the wind's direction drifts about its mean as
``toward(t) = toward + amplitude sin(2 pi t / period)`` (t the mission clock), and the leak
plume follows it (:class:`MeanderingPlume`). Each momentary plume is this steady plume in
the direction of the moment, quasi-steady: the gas takes seconds to cross the area, the
direction drifts over minutes. They are computed once per mission at 1 degree steps
across the amplitude (``MEANDER_STEP_DEG``) with ``MEANDER_SUB``^3 points per cell (about
0.1 s each at 1 m cells; within a few per cent of the peak of the stored plume's 15^3,
see above) and interpolated linearly between, scaled as the stored plume (divided by the
mean direction's peak). The estimate is scored against the plume averaged over the mission
so far (:meth:`MeanderingPlume.mean_until`, on a grid of a 120th of the period).

References
----------
Briggs, G. A. (1973). Diffusion estimation for small emissions. ATDL Contribution File
    No. 79, NOAA Atmospheric Turbulence and Diffusion Laboratory, Oak Ridge, TN. As
    tabulated in Seinfeld, J. H. and Pandis, S. N., Atmospheric Chemistry and Physics
    (Wiley), chapter on Gaussian plume dispersion, and in Griffiths, R. F. (1994), Errors
    in the use of the Briggs parameterization for atmospheric dispersion coefficients,
    Atmospheric Environment 28, 2861-2865.
Turner, D. B. (1970). Workbook of Atmospheric Dispersion Estimates. US EPA, AP-26
    (Gaussian plume with image source; virtual point sources).
US EPA (1995). User's Guide for the Industrial Source Complex (ISC3) Dispersion Models,
    EPA-454/B-95-003 (volume sources: sigma_y0 = side / 4.3; virtual distances).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

# class: (a_y, a_z, b_z, p_z); sy = a_y x (1 + 1e-4 x)^-1/2, sz = a_z x (1 + b_z x)^p_z, x in m
BRIGGS_RURAL = {
    "A": (0.22, 0.20, 0.0, 0.0),
    "B": (0.16, 0.12, 0.0, 0.0),
    "C": (0.11, 0.08, 2e-4, -0.5),
    "D": (0.08, 0.06, 1.5e-3, -0.5),
    "E": (0.06, 0.03, 3e-4, -1.0),
    "F": (0.04, 0.016, 3e-4, -1.0),
}
SUB = 15
FLOOR = 1e-3
DECIMALS = 6


@dataclass(frozen=True)
class Leak:
    """A continuous point leak in a steady wind.

    Parameters
    ----------
    source_m : (x, y, z) of the source in the mission frame, m; z is the release height H.
    toward_deg : direction the wind blows toward, degrees counter-clockwise from east (+x).
    wind_mps : mean wind speed, m/s.
    stability : Pasquill stability class, "A" (very unstable) .. "F" (stable).
    source_size_m : edge of the source volume, m (sets the initial spread, see the module).
    """

    source_m: tuple[float, float, float]
    toward_deg: float
    wind_mps: float
    stability: str
    source_size_m: float = 1.0


LEAKS = {
    "leak_unstable": Leak((3.3, 4.6, 1.2), 35.0, 2.0, "B"),
    "leak_neutral": Leak((16.4, 3.7, 0.7), 110.0, 4.0, "D"),
    "leak_stable": Leak((2.6, 13.8, 0.6), -15.0, 2.0, "F"),
}


def sigmas_m(x_m, stability: str) -> tuple[np.ndarray, np.ndarray]:
    """Briggs (1973) open-country spreads (sigma_y, sigma_z) in m at downwind distance ``x_m``."""
    a_y, a_z, b_z, p_z = BRIGGS_RURAL[stability]
    x = np.asarray(x_m, dtype=np.float64)
    return a_y * x / np.sqrt(1.0 + 1e-4 * x), a_z * x * (1.0 + b_z * x) ** p_z


def virtual_distances_m(leak: Leak) -> tuple[float, float]:
    """Distances upwind of the source at which the spreads reach the source's initial size."""
    return _virtual_distances_m(leak.source_size_m, leak.stability)


@functools.lru_cache(maxsize=64)
def _virtual_distances_m(source_size_m: float, stability: str) -> tuple[float, float]:
    s0 = source_size_m / 4.3
    from scipy.optimize import brentq  # here: agent processes that import this module need no scipy

    return tuple(brentq(lambda x, k=k: float(sigmas_m(x, stability)[k]) - s0, 0.0, 1e5, xtol=1e-12)
                 for k in (0, 1))


def concentration_per_emission(points_m: np.ndarray, leak: Leak, reflect: bool = True) -> np.ndarray:
    """C / Q in s m^-3 at ``points_m`` (..., 3) = (x, y, z) in the mission frame.

    ``reflect=False`` drops the image source (gas would pass through the ground); it is there
    to show what the reflection adds.
    """
    p = np.asarray(points_m, dtype=np.float64)
    sx, sy, h = leak.source_m
    th = math.radians(leak.toward_deg)
    c, s = math.cos(th), math.sin(th)
    dx, dy = p[..., 0] - sx, p[..., 1] - sy
    down, cross = c * dx + s * dy, -s * dx + c * dy
    xv_y, xv_z = virtual_distances_m(leak)
    ahead = down > 0
    d = np.where(ahead, down, 0.0)
    sig_y = sigmas_m(d + xv_y, leak.stability)[0]
    sig_z = sigmas_m(d + xv_z, leak.stability)[1]
    z = p[..., 2]
    vertical = np.exp(-0.5 * ((z - h) / sig_z) ** 2)
    if reflect:
        vertical = vertical + np.exp(-0.5 * ((z + h) / sig_z) ** 2)
    out = np.exp(-0.5 * (cross / sig_y) ** 2) * vertical / (2.0 * math.pi * leak.wind_mps * sig_y * sig_z)
    return np.where(ahead, out, 0.0)


def cell_average(leak: Leak, shape: tuple[int, int, int], cell_m: float, sub: int = SUB,
                 reflect: bool = True) -> np.ndarray:
    """C / Q averaged over each cubic cell of ``cell_m`` (midpoint rule, ``sub``^3 points), [z, y, x].

    One pass per sub-cell offset in z and y, all the x offsets at once, keeps the memory at
    ``sub`` grids whatever ``sub`` is; the offsets are summed one by one, in order.
    """
    z, y, x = np.meshgrid(*[np.arange(n, dtype=np.float64) * cell_m for n in shape], indexing="ij")
    offsets = (np.arange(sub) + 0.5) / sub * cell_m
    xs = x[None] + offsets[:, None, None, None]                    # (sub, *shape)
    total = np.zeros(shape)
    for oz in offsets:
        for oy in offsets:
            pts = np.stack(np.broadcast_arrays(xs, y + oy, z + oz), axis=-1)
            for c in concentration_per_emission(pts, leak, reflect):
                total += c
    return total / sub ** 3


def leak_plume(name: str, shape: tuple[int, int, int], cell_m: float = 1.0) -> np.ndarray:
    """The named leak as stored: cell averages over ``shape`` [z, y, x], peak 1, floor 1e-3."""
    c = cell_average(LEAKS[name], shape, cell_m)
    c = c / c.max()
    c[c < FLOOR] = 0.0
    return np.round(c, DECIMALS)


MEANDER_STEP_DEG = 1.0
MEANDER_SUB = 5
MEAN_STEPS_PER_PERIOD = 120


def meander_deg(t_s, base_deg: float, amplitude_deg: float, period_s: float):
    """The direction the wind blows toward at mission time ``t_s``, degrees CCW from east."""
    return base_deg + amplitude_deg * np.sin(2.0 * math.pi * np.asarray(t_s, float) / period_s)


class MeanderingPlume:
    """A leak plume whose wind direction meanders (module docstring), on the state vector.

    Parameters
    ----------
    table : (K, n_state) float
        The plume at each of ``angles_deg``, ppm above background.
    angles_deg : (K,) float
        Evenly spaced wind directions, degrees.
    base_deg, amplitude_deg, period_s : float
        The meander: mean direction, amplitude (degrees) and period (s).
    """

    def __init__(self, table: np.ndarray, angles_deg: np.ndarray, base_deg: float, amplitude_deg: float,
                 period_s: float):
        self.table, self.angles = np.asarray(table, float), np.asarray(angles_deg, float)
        self.base_deg, self.amplitude_deg, self.period_s = base_deg, amplitude_deg, period_s
        self.dt_s = period_s / MEAN_STEPS_PER_PERIOD

    def _weights(self, t_s) -> np.ndarray:
        """(T, K) linear-interpolation weights of the table at times ``t_s`` (T,)."""
        a = meander_deg(np.atleast_1d(t_s), self.base_deg, self.amplitude_deg, self.period_s)
        k = len(self.angles)
        u = np.clip((a - self.angles[0]) / (self.angles[1] - self.angles[0]) if k > 1 else 0 * a, 0, k - 1)
        i = np.minimum(u.astype(int), max(k - 2, 0))
        f = u - i
        w = np.zeros((len(a), k))
        w[np.arange(len(a)), i] = 1.0 - f
        if k > 1:
            w[np.arange(len(a)), i + 1] += f
        return w

    def at(self, t_s: float) -> np.ndarray:
        """The plume of the moment ``t_s``, (n_state,)."""
        return self._weights(t_s)[0] @ self.table

    def mean_until(self, t_s: float) -> np.ndarray:
        """The plume averaged over mission times [0, t_s] (the mean of the momentary plumes
        on a grid of ``period / 120``; t = 0 alone for t_s below one step), (n_state,)."""
        grid = np.arange(0.0, max(float(t_s), 0.0) + 1e-9, self.dt_s)
        return self._weights(grid).mean(axis=0) @ self.table


def meandering_plume(name: str, world, peak_ppm: float, amplitude_deg: float, period_s: float) -> MeanderingPlume:
    """Leak ``name``'s plume with its wind meandering by ±``amplitude_deg`` over ``period_s``,
    on ``world``'s state vector, in ppm above background (the stored plume's scale)."""
    from dataclasses import replace

    leak = LEAKS[name]
    n = max(1, int(math.ceil(amplitude_deg / MEANDER_STEP_DEG)))
    angles = leak.toward_deg + np.linspace(-n, n, 2 * n + 1) * MEANDER_STEP_DEG
    cells = [cell_average(replace(leak, toward_deg=float(a)), world.shape, world.voxel_m, MEANDER_SUB)
             for a in angles]
    scale = cells[n].max()
    table = []
    for c in cells:
        c = c / scale
        c[c < FLOOR] = 0.0
        table.append(peak_ppm * world.truth_state(c))
    return MeanderingPlume(np.array(table), angles, leak.toward_deg, amplitude_deg, period_s)


def plume_over_time(setup) -> MeanderingPlume | None:
    """The mission's moving plume (``scenario.wind``), or None when it does not move."""
    sc = setup.cfg.scenario
    if sc.wind.meander_deg <= 0:
        return None
    return meandering_plume(sc.plume, setup.world, sc.peak_ppm, sc.wind.meander_deg, sc.wind.meander_period_s)
