"""The simulated TDLAS sensor: line integrals of the ground-truth plume (simulation).

A reading is the integral of the true concentration along the beam between the rover's and
the drone's actual positions, plus the ambient background over the beam's length, in ppm·m
(Beer-Lambert: a real TDLAS sees every methane molecule on the path), or an invalid
reading with its cause (:data:`swarm.sensors.INVALID_CAUSES`). ``model="matched"``
integrates with the reconstruction's own beam model, as the thesis' simulation did;
``model="exact"`` uses exact chord lengths, so a Bresenham reconstruction then faces a
realistic model error.

The device's errors follow its specification (``swarm.sensors.SPECS``, from the datasheets
of the thesis' market study, docs/method.md §1), in this order:

1. the beam's distance outside the device's range: ``out_of_range``;
2. one device reading per response time over the dwell (:func:`swarm.sensors.samples_per_reading`),
   each of ``gain * column + noise``: a gain error drawn once per sensor and mission,
   uniform within ±accuracy, and a Gaussian noise floor (one display step, our assumption:
   the datasheets state none);
3. each device reading quantised to the display step; above the range ``saturated``,
   below it ``below_range``: one such reading makes the beam reading invalid (a saturated
   reading has no value to average);
4. missed returns: a retro-reflector's return falls as 1 / R^2 and fluctuates as fully
   developed speckle (exponentially distributed power; Goodman, Speckle Phenomena in
   Optics, 2007, ch. 3). With the device's maximum distance as the range at which the mean
   return equals the detection threshold, a device reading is lost with probability
   ``1 - exp(-(R / R_max)^2)``. Lost readings are left out of the average; all lost:
   ``no_return``;
5. the beam reading is the mean of the remaining device readings.

``spec="ideal"`` is none of this: one exact reading, plus ``noise_std`` if given (and the
random stream is drawn from as before: no gain draw, one normal per reading).
"""

from __future__ import annotations

import math

import numpy as np

from swarm.beams import beam_columns
from swarm.sensors import SPECS, samples_per_reading
from swarm.world import World


class SimTDLAS:
    """Simulated TDLAS over a known plume.

    Parameters
    ----------
    world : World
    truth : (n_state,) float
        True concentration of each state voxel, ppm above the background.
    traversal : str
        The reconstruction's beam model, used when ``model == "matched"``.
    model : {"matched", "exact"}
    max_range_m : float
        The mission's beam range (``sensor.max_range_m``), m.
    noise_std : float
        Standard deviation of additive noise, ppm·m (on top of the specification's).
    rng : numpy.random.Generator
    spec : str
        ``sensor.spec`` (``swarm.sensors.SPECS``).
    background_ppm : float
        Ambient concentration, ppm: adds ``background_ppm * length`` to every column.
    dwell_s : float
        Time the reading averages over, s.
    plume : sim.leaks.MeanderingPlume or None
        A plume that moves: a reading at mission time t sees ``plume.at(t)`` instead of
        ``truth``.
    """

    def __init__(self, world: World, truth: np.ndarray, traversal: str, model: str,
                 max_range_m: float, noise_std: float, rng: np.random.Generator,
                 spec: str = "ideal", background_ppm: float = 0.0, dwell_s: float = 1.0, plume=None):
        self.world, self.truth, self.plume = world, truth, plume
        self.traversal = traversal if model == "matched" else "exact"
        self.max_range_m, self.noise_std, self.rng = max_range_m, noise_std, rng
        self.spec = SPECS[spec]
        self.background_ppm = float(background_ppm)
        self.samples = samples_per_reading(self.spec, dwell_s)
        self.gain = 1.0
        """This sensor's gain error for the mission (1 + uniform on ±accuracy)."""
        if self.spec.accuracy > 0:
            self.gain = 1.0 + float(rng.uniform(-self.spec.accuracy, self.spec.accuracy))

    def column(self, ugv_m, uav_m, time_s: float = 0.0) -> tuple[float | None, float]:
        """The true column between two positions at mission time ``time_s``, ppm·m,
        background included (None without line of sight or beyond the mission's range),
        and the beam's length, m."""
        truth = self.truth if self.plume is None else self.plume.at(time_s)
        beam = beam_columns(self.world, ugv_m, uav_m, truth, self.traversal, self.max_range_m)
        length = float(beam.length_m[0])
        if not beam.valid[0]:
            return None, length
        value = float(beam.column[0])
        if self.background_ppm:
            value += self.background_ppm * length
        return value, length

    def read(self, ugv_m, uav_m, time_s: float = 0.0) -> tuple[float | None, str | None]:
        """One beam reading between two positions (metres) at mission time ``time_s``:
        (value in ppm·m, None), or (None, cause) for an invalid one (module docstring)."""
        value, length = self.column(ugv_m, uav_m, time_s)
        if value is None:
            return None, "no_line_of_sight"
        return self._reading(np.full(self.samples, value), np.full(self.samples, length))

    def read_window(self, ugv_m, uav_samples_m, time_s: float = 0.0) -> tuple[float | None, str | None]:
        """One sweep reading: the mean of one device reading at each of the drone's sample
        positions (k, 3), m, from the rover at ``ugv_m`` (the laser tracks the drone, so
        every device reading is a beam of its own), at mission time ``time_s`` (for a plume
        that moves). Invalid as :meth:`read`; without line of sight at any sample,
        ``no_line_of_sight``."""
        uav = np.asarray(uav_samples_m, float).reshape(-1, 3)
        truth = self.truth if self.plume is None else self.plume.at(time_s)
        beams = beam_columns(self.world, np.repeat(np.asarray(ugv_m, float)[None], len(uav), axis=0), uav,
                             truth, self.traversal, self.max_range_m)
        if not beams.valid.all():
            return None, "no_line_of_sight"
        columns = beams.column + self.background_ppm * beams.length_m
        return self._reading(columns, beams.length_m)

    def _reading(self, columns: np.ndarray, lengths: np.ndarray) -> tuple[float | None, str | None]:
        """The mean of device readings of true ``columns`` (k,) over beams of ``lengths`` (k,)."""
        spec = self.spec
        if spec.name == "ideal":
            value = float(columns.mean())
            if self.noise_std > 0:
                value += float(self.rng.normal(0.0, self.noise_std))
            return value, None
        if not np.all((spec.min_range_m <= lengths) & (lengths <= spec.max_range_m)):
            return None, "out_of_range"
        values, status = self.device_readings(columns, lengths, len(columns))
        for st, cause in (("SAT", "saturated"), ("LOW", "below_range")):
            if np.any(status == st):
                return None, cause
        kept = status == "OK"
        if not kept.any():
            return None, "no_return"
        return float(values[kept].mean()), None

    def device_readings(self, column_ppm_m, length_m, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``n`` device readings of beams whose true columns are ``column_ppm_m`` (background
        included; scalar or (n,)) and lengths ``length_m`` (scalar or (n,)): values (n,) in
        ppm·m (NaN unless OK) and statuses (n,) of ``swarm.tdlas_line.STATUSES`` (OK, SAT,
        LOW, NORET), as the device would report them."""
        spec = self.spec
        noise = math.hypot(spec.noise_ppm_m, self.noise_std)
        values = self.gain * np.asarray(column_ppm_m, float) + self.rng.normal(0.0, noise, n)
        if spec.step_ppm_m > 0:
            values = np.round(values / spec.step_ppm_m) * spec.step_ppm_m
        lost = self.rng.random(n) < return_lost_probability(length_m, spec.max_range_m)
        status = np.where(values > spec.max_ppm_m, "SAT", np.where(values < spec.min_ppm_m, "LOW",
                                                                    np.where(lost, "NORET", "OK")))
        return np.where(status == "OK", values, np.nan), status

    def measure(self, ugv_m, uav_m) -> float | None:
        """One reading (ppm·m), or None if it is invalid (:meth:`read` says why)."""
        return self.read(ugv_m, uav_m)[0]


class SimInstrument:
    """A simulated TDLAS as a sensor agent's instrument (``runtime.sensor: simulated``,
    ``agents.sensor.Instrument``): each reading goes through :meth:`SimTDLAS.read`, as in
    the fast simulator, so an invalid one carries its cause; with pose errors
    (``sim.gnss.PoseErrors``) along the true line, reported at the reported poses, as the
    fast simulator does."""

    name = "simulated"

    def __init__(self, sensor: SimTDLAS, poses=None):
        self.sensor, self.poses = sensor, poses

    async def start(self) -> "SimInstrument":
        return self

    def health(self) -> None:
        return None

    def describe(self, why: str) -> str:
        return why

    def read(self, ugv_id: str, uav_id: str, ugv_m, uav_m, time_s: float, wall_window=None):
        ugv_m, uav_m = np.asarray(ugv_m, float), np.asarray(uav_m, float)
        if self.poses is not None:
            true_ugv, true_uav, ugv_m, uav_m = self.poses.beam(ugv_id, uav_id, ugv_m, uav_m, time_s)
        else:
            true_ugv, true_uav = ugv_m, uav_m
        value, cause = self.sensor.read(true_ugv, true_uav, time_s)
        return value, cause, tuple(ugv_m), tuple(uav_m)

    def read_window(self, ugv_id: str, uav_id: str, ugv_m, uav_samples_m, uav_mid_m, time_s: float,
                    wall_window=None):
        """A sweep reading (:meth:`SimTDLAS.read_window`) along the true lines, reported at
        the rover's and the window's middle drone position plus their GNSS errors at
        ``time_s``, as the fast simulator reports them (a flying drone's jitter left out):
        ``(value, cause, ugv_m, uav_m)``."""
        value, cause = self.sensor.read_window(ugv_m, uav_samples_m, time_s)
        ugv_m, uav_m = np.asarray(ugv_m, float), np.asarray(uav_mid_m, float)
        if self.poses is not None:
            ugv_m = ugv_m + self.poses.gnss_error(ugv_id, time_s)
            uav_m = uav_m + self.poses.gnss_error(uav_id, time_s)
        return value, cause, tuple(ugv_m), tuple(uav_m)

    async def close(self) -> None:
        pass


def return_lost_probability(range_m, max_range_m: float):
    """Probability that one device reading's return is lost at ``range_m`` (scalar or
    array, m) (module: 1/R^2 return, speckle-distributed power, mean at the threshold at
    ``max_range_m``)."""
    if not math.isfinite(max_range_m):
        return 0.0
    return 1.0 - np.exp(-(np.asarray(range_m, float) / max_range_m) ** 2)
