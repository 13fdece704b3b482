"""TDLAS specifications: the datasheet figures of each device class, and what they imply.

One home for the figures of ``sensor.spec``. The simulated device (``sim.tdlas``), the
device emulator (``sim.tdlas_device``), the device driver (``agents.drivers.tdlas``) and
the reconstruction's noise level (:func:`noise_std_ppm_m`) all read them from here.

Figures from the thesis' market study of TDLAS devices (docs/method.md §1), as issue 13 names
them per device:

=========  ===================  =========  ========  ========  ===========
spec       range, ppm·m         step       accuracy  response  distance, m
=========  ===================  =========  ========  ========  ===========
rlgd100    1 - 9 999            1          ±10 %     0.1 s     30
ici        0 - 40 000           1          ±10 % *   0.5 s     0.5 - 50
u10        0 - 50 000           1 *        ±10 % *   0.025 s   150
=========  ===================  =========  ========  ========  ===========

``*``: the market study states no figure for that device; we take its "typical spec"
(resolution 1 ppm·m, accuracy ±10 %). Where a datasheet gives no lower distance, beams
of any length are allowed.

The datasheets give no noise figure. We take the additive noise floor to be one display
step (standard deviation ``noise_ppm_m`` = ``step_ppm_m``): a device whose noise were much
larger would not display 1 ppm·m steps, and one whose noise were much smaller would
display finer ones. This is our assumption, marked as such wherever it is used.

The accuracy band is taken as a gain error drawn uniformly within ±accuracy once per
sensor and mission (a calibration offset, constant over a mission).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

INVALID_CAUSES = ("no_line_of_sight", "out_of_range", "saturated", "below_range", "no_return",
                  "device_silent", "device_error", "lost_track")
"""Why a reading is invalid (``summary.json``'s ``readings_invalid``): no line of sight
between the poses; the beam longer (or shorter) than the device's distance range; the
column above the device's range (reported as saturated, never as a value); below its
range; the return lost (reflector too far or off the beam); the device silent; the
device reported a fault or sent no valid line (checksum errors, garbage); during a sweep,
the line of sight turned faster than the pan-tilt unit can follow (``sensor.track_rate_dps``)."""


@dataclass(frozen=True)
class SensorSpec:
    """One device class's datasheet figures (module table). Columns in ppm·m."""

    name: str
    min_ppm_m: float
    """Lowest reading the device reports as a value; below it: ``below_range``."""
    max_ppm_m: float
    """Highest reading; above it: ``saturated``."""
    step_ppm_m: float
    """Display resolution (quantisation step); 0: none."""
    accuracy: float
    """Gain error bound, fraction (0.1 = ±10 %)."""
    response_s: float
    """Response time: the device outputs one reading per response time."""
    min_range_m: float
    max_range_m: float
    """Beam distance range (rover to reflector), m; inf: unlimited."""
    noise_ppm_m: float
    """Additive noise floor (std per reading, ppm·m): one step, our assumption (module)."""

    @property
    def rate_hz(self) -> float:
        """Readings per second, 1 / response time."""
        return 1.0 / self.response_s


SPECS = {
    "ideal": SensorSpec("ideal", -math.inf, math.inf, 0.0, 0.0, 0.1, 0.0, math.inf, 0.0),
    "rlgd100": SensorSpec("rlgd100", 1.0, 9999.0, 1.0, 0.10, 0.1, 0.0, 30.0, 1.0),
    "ici": SensorSpec("ici", 0.0, 40000.0, 1.0, 0.10, 0.5, 0.5, 50.0, 1.0),
    "u10": SensorSpec("u10", 0.0, 50000.0, 1.0, 0.10, 0.025, 0.0, 150.0, 1.0),
}
"""``sensor.spec`` -> its figures. ``ideal``: no error of its own (today's simulated
sensor: exact columns, only ``sensor.noise_std``), one reading per dwell."""


def samples_per_reading(spec: SensorSpec, dwell_s: float) -> int:
    """Device readings averaged into one beam reading: one per response time over the dwell
    (at least one). ``ideal`` takes one."""
    if spec.name == "ideal":
        return 1
    return max(1, int(math.floor(dwell_s / spec.response_s + 1e-9)))


def noise_std_ppm_m(spec: SensorSpec, dwell_s: float, extra_std_ppm_m: float = 0.0) -> float:
    """The additive noise of one beam reading (the mean over the dwell), ppm·m.

    Each device reading carries the noise floor, ``extra_std_ppm_m`` (``sensor.noise_std``)
    and its rounding to the step (std step / sqrt(12); independent from reading to reading
    because the noise floor, one step, dithers it); the mean of :func:`samples_per_reading`
    readings divides their variance by that number. 0 for ``ideal`` without extra noise."""
    n = samples_per_reading(spec, dwell_s)
    return math.sqrt((spec.noise_ppm_m ** 2 + extra_std_ppm_m ** 2 + spec.step_ppm_m ** 2 / 12.0) / n)


def gain_std(spec: SensorSpec) -> float:
    """Standard deviation of the gain error, fraction: uniform on ±accuracy, accuracy / sqrt(3)."""
    return spec.accuracy / math.sqrt(3.0)


def sweep_window_s(cfg) -> float | None:
    """The time one sweep reading of mission ``cfg`` averages over, s (None without
    ``strategy.sweep``): long enough for the drone to move half a voxel at cruise speed
    (adjacent readings then differ by more than the beam model resolves), and never shorter
    than one device reading (the response time)."""
    if not cfg.strategy.sweep:
        return None
    return max(SPECS[cfg.sensor.spec].response_s, 0.5 * cfg.world.voxel_m / cfg.uav.speed_mps)


def sweep_windows(t_from_s: float, t_to_s: float, window_s: float) -> np.ndarray:
    """The end times of the whole sweep windows between ``t_from_s`` and ``t_to_s`` (k,), s.

    A sweep reading is the mean of the device readings in one window, reported at the
    drone's pose at the window's middle."""
    k = int(np.floor((t_to_s - t_from_s) / window_s + 1e-9))
    return t_from_s + window_s * np.arange(1, k + 1)


def sample_times(window_end_s: float, window_s: float, spec: SensorSpec) -> np.ndarray:
    """The device's reading times within the window ending at ``window_end_s`` (k,), s: one
    per response time, centred in the window (at least one)."""
    k = max(1, int(np.floor(window_s / spec.response_s + 1e-9)))
    return window_end_s - window_s + (np.arange(k) + 0.5) * (window_s / k)


MAX_PATH = 80
"""Most drone positions a sweep reading carries (``Measurement.uav_path_m``): 40 Hz, the
fastest TDLAS of the market study, over a 2-s window."""


def reported_path(samples_m: np.ndarray, mid_m: np.ndarray, reported_mid_m) -> tuple:
    """A sweep reading's drone positions as reported, for its beam (the mean of the beams
    to them): the true ``samples_m`` (k, 3) shifted by the middle pose's report error
    (``reported_mid_m - mid_m``), at most :data:`MAX_PATH` of them, evenly chosen."""
    path = np.asarray(samples_m, float).reshape(-1, 3) + (np.asarray(reported_mid_m, float) - mid_m)
    if len(path) > MAX_PATH:
        path = path[np.linspace(0, len(path) - 1, MAX_PATH).round().astype(int)]
    return tuple(map(tuple, path.tolist()))


def line_of_sight_rate_dps(ugv_m: np.ndarray, uav_a_m: np.ndarray, uav_b_m: np.ndarray,
                           dt_s: float) -> float:
    """How fast the line of sight from the rover turns while the drone moves from ``uav_a_m``
    to ``uav_b_m`` in ``dt_s``, degrees per second: what a pan-tilt unit must slew to keep
    the laser on the reflector (``sensor.track_rate_dps``)."""
    a = np.asarray(uav_a_m, float) - np.asarray(ugv_m, float)
    b = np.asarray(uav_b_m, float) - np.asarray(ugv_m, float)
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na == 0 or nb == 0 or dt_s <= 0:
        return 0.0
    cos = float(np.clip(a @ b / (na * nb), -1.0, 1.0))
    return math.degrees(math.acos(cos)) / dt_s
