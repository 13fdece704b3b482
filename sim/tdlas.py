"""The simulated TDLAS sensor: line integrals of the ground-truth plume (simulation).

A reading is the integral of the true concentration along the beam between the rover's and
the drone's actual positions (concentration x m), or nothing without line of sight or
beyond the range. ``model="matched"`` integrates with the reconstruction's own beam model,
as the thesis' simulation did; ``model="exact"`` uses exact chord lengths, so a Bresenham
reconstruction then faces a realistic model error. Optional additive Gaussian noise.
"""

from __future__ import annotations

import numpy as np

from swarm.beams import beam_rows
from swarm.world import World


class SimTDLAS:
    """Simulated TDLAS over a known plume.

    Parameters
    ----------
    world : World
    truth : (n_state,) float
        True concentration of each state voxel.
    traversal : str
        The reconstruction's beam model, used when ``model == "matched"``.
    model : {"matched", "exact"}
    max_range_m : float
    noise_std : float
        Standard deviation of additive noise, concentration x m.
    rng : numpy.random.Generator
    """

    def __init__(self, world: World, truth: np.ndarray, traversal: str, model: str,
                 max_range_m: float, noise_std: float, rng: np.random.Generator):
        self.world, self.truth = world, truth
        self.traversal = traversal if model == "matched" else "exact"
        self.max_range_m, self.noise_std, self.rng = max_range_m, noise_std, rng

    def measure(self, ugv_m, uav_m) -> float | None:
        """One reading between two positions (metres), or None without line of sight."""
        rows = beam_rows(self.world, np.asarray(ugv_m, float)[None], np.asarray(uav_m, float)[None],
                         self.traversal, self.max_range_m)
        if not rows.valid[0]:
            return None
        value = float((rows.rows @ self.truth)[0])
        if self.noise_std > 0:
            value += float(self.rng.normal(0.0, self.noise_std))
        return value
