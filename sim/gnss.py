"""Pose errors (simulation): what the vehicles report of where they are, against where they are.

A vehicle's reported position is its true position plus its GNSS error (``ugv.gnss``,
``uav.gnss``); a drone's true position also wanders about the point it holds (hover
jitter, ``uav.hover_jitter_m``). The simulated TDLAS measures along the true line; the
reading is reported, and reconstructed, at the reported poses, as in the field. The fast
simulator and the runtime's simulated sensor apply them here, in one place
(:meth:`PoseErrors.beam`), at the beam's ends when the reading is taken.

The kinds of GNSS (``GNSS``; the issue's figures, stated as our assumptions where no
datasheet is at hand):

========  =====================  ================  ===============
gnss      horizontal, RMS (m)    vertical, std (m)  time constant
========  =====================  ================  ===============
none      0                      0                 -
rtk       0.02                   0.02              300 s
standard  1.5                    3.0               300 s
========  =====================  ================  ===============

Each axis's error is a first-order Gauss-Markov process (an Ornstein-Uhlenbeck process:
exponentially correlated, ``E[e(t) e(t + d)] = std^2 exp(-|d| / tau)``), the usual model of
a GNSS receiver's slowly wandering error (multipath, atmosphere, satellite geometry), with
the per-axis std ``horizontal / sqrt(2)`` east and north, ``vertical`` up. A rover's
vertical error is not applied: its sensor stands on the ground at a known height, which
the mission frame fixes. Hover jitter is the same kind of process on all three axes, std
``uav.hover_jitter_m`` and time constant :data:`JITTER_TAU_S`.

Each process is a pure function of the config seed, the vehicle and the mission time: it is
sampled exactly on a grid (step ``tau / 50``, a stationary start at t = 0) drawn from the
vehicle's own random stream (``swarm.build.pose_rngs``) and interpolated linearly between,
so the fast simulator, a sensor agent and the allocator that scores a runtime mission all
see the same error at the same time. References: Rankin, "GPS and differential GPS: an
error model for sensor simulation", IEEE PLANS 1994 (Gauss-Markov GNSS errors).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

JITTER_TAU_S = 2.0
"""Time constant of a drone's hover jitter, s: position hold corrects gusts within seconds
(our assumption)."""


@dataclass(frozen=True)
class GnssSpec:
    """One kind of GNSS: horizontal RMS error (m), vertical std (m), time constant (s)."""

    name: str
    horizontal_m: float
    vertical_m: float
    tau_s: float


GNSS = {
    "none": GnssSpec("none", 0.0, 0.0, 300.0),
    "rtk": GnssSpec("rtk", 0.02, 0.02, 300.0),
    "standard": GnssSpec("standard", 1.5, 3.0, 300.0),
}
"""``ugv.gnss`` / ``uav.gnss`` -> its figures (module table)."""


class GaussMarkov:
    """A first-order Gauss-Markov process in 3 axes, a function of time.

    Parameters
    ----------
    std_m : (3,) float
        Stationary standard deviation per axis (east, north, up), m.
    tau_s : float
        Time constant, s.
    rng : numpy.random.Generator
        Its own stream: the samples are drawn from it in time order only.
    """

    STEPS_PER_TAU = 50
    """Grid steps per time constant: linear interpolation between samples whose correlation
    is exp(-1/50) keeps 99 % of the variance midway."""
    CHUNK = 4096

    def __init__(self, std_m, tau_s: float, rng: np.random.Generator):
        self.std = np.asarray(std_m, float)
        self.tau_s, self.rng = float(tau_s), rng
        self.dt_s = self.tau_s / self.STEPS_PER_TAU
        self._a = math.exp(-self.dt_s / self.tau_s)
        self._x = (self.std * rng.standard_normal(3))[None]

    def _extend(self, n: int) -> None:
        from scipy.signal import lfilter

        b = math.sqrt(1.0 - self._a ** 2)
        while len(self._x) < n:  # in whole chunks: the samples do not depend on who asked when
            w = self.rng.standard_normal((self.CHUNK, 3)) * self.std * b
            x, _ = lfilter([1.0], [1.0, -self._a], w, axis=0, zi=(self._a * self._x[-1])[None])
            self._x = np.concatenate([self._x, x])

    def at(self, t_s: float) -> np.ndarray:
        """The error at mission time ``t_s`` (>= 0), m."""
        u = max(float(t_s), 0.0) / self.dt_s
        i = int(u)
        self._extend(i + 2)
        f = u - i
        return (1.0 - f) * self._x[i] + f * self._x[i + 1]


class PoseErrors:
    """The pose errors of one mission's vehicles (module docstring).

    Parameters
    ----------
    cfg : swarm.config.MissionConfig
    ugv_ids, uav_ids : list of str
        The mission's vehicles, in the setup's order.
    rngs : list of numpy.random.Generator
        Two per vehicle, rovers then drones (``swarm.build.pose_rngs``): its GNSS error's
        and its jitter's.
    """

    def __init__(self, cfg, ugv_ids, uav_ids, rngs):
        self.enabled = cfg.pose_errors
        """Whether any error is simulated: without, :meth:`beam` returns its poses as given."""
        self.gnss: dict[str, GaussMarkov | None] = {}
        self.jitter: dict[str, GaussMarkov | None] = {}
        ids = [(v, "ugv") for v in ugv_ids] + [(v, "uav") for v in uav_ids]
        for k, (vid, kind) in enumerate(ids):
            spec = GNSS[(cfg.ugv if kind == "ugv" else cfg.uav).gnss]
            h = spec.horizontal_m / math.sqrt(2.0)
            std = (h, h, spec.vertical_m if kind == "uav" else 0.0)
            self.gnss[vid] = GaussMarkov(std, spec.tau_s, rngs[2 * k]) if any(std) else None
            j = cfg.uav.hover_jitter_m if kind == "uav" else 0.0
            self.jitter[vid] = GaussMarkov((j, j, j), JITTER_TAU_S, rngs[2 * k + 1]) if j > 0 else None

    def gnss_error(self, vid: str, t_s: float) -> np.ndarray:
        """Vehicle ``vid``'s GNSS error at ``t_s``: reported minus true position, m."""
        g = self.gnss.get(vid)
        return np.zeros(3) if g is None else g.at(t_s)

    def beam(self, ugv_id: str, uav_id: str, ugv_m, uav_m, t_s: float):
        """The ends of a beam read at mission time ``t_s`` between the vehicles, which the
        simulation has at ``ugv_m`` and ``uav_m`` (m): ``(true_ugv, true_uav, reported_ugv,
        reported_uav)``. The drone's true position is where it holds plus its jitter; each
        reported one is the true one plus its GNSS error."""
        if not self.enabled:
            return ugv_m, uav_m, ugv_m, uav_m
        true_ugv = np.asarray(ugv_m, float)
        true_uav = np.asarray(uav_m, float)
        jitter = self.jitter.get(uav_id)
        if jitter is not None:
            true_uav = true_uav + jitter.at(t_s)
        return (true_ugv, true_uav, true_ugv + self.gnss_error(ugv_id, t_s),
                true_uav + self.gnss_error(uav_id, t_s))

    def true_of_reported(self, vid: str, reported_m, t_s: float) -> np.ndarray:
        """Where vehicle ``vid`` truly was when it reported ``reported_m`` at ``t_s``."""
        return np.asarray(reported_m, float) - self.gnss_error(vid, t_s)


def pose_errors(setup) -> PoseErrors:
    """The pose errors of ``setup``'s mission (``swarm.build.Setup``), from its config seed."""
    from swarm.build import pose_rngs

    ugvs, uavs = list(setup.ugvs), list(setup.uavs)
    return PoseErrors(setup.cfg, ugvs, uavs, pose_rngs(setup.cfg.seed, len(ugvs) + len(uavs)))
