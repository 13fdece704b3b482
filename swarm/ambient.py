"""The ambient background a TDLAS sees, and how the reconstruction removes it.

A TDLAS reading is the methane column along the beam, ppm·m: the plume's (the state
vector, ppm above the background) plus the ambient background over the beam's length,
``y = m^T x + b L``. The reconstruction solves for ``x`` from ``y - b L``; ``b`` is either
known (``sensor.background: known``, :class:`KnownBackground`) or one more unknown
(``estimate``, :class:`EstimatedBackground`). One class per mode, chosen once
(:func:`make_background`); the mission core adds every valid reading through it.

Note that ``L = m^T 1`` (a beam's row sums to its length), so the data alone cannot tell a
background from a uniform plume: only the reconstruction's prior (and non-negativity) can.
"""

from __future__ import annotations

import numpy as np


class KnownBackground:
    """Subtracts the known ``background_ppm * length`` from each reading."""

    def __init__(self, background_ppm: float):
        self.ppm = float(background_ppm)
        """The background, ppm."""

    def add(self, recon, row, value_ppm_m: float, length_m: float) -> None:
        """Add one valid reading (ppm·m) of a beam of ``length_m`` and ``row`` to ``recon``."""
        recon.add(row, value_ppm_m - self.ppm * length_m if self.ppm else value_ppm_m)

    def solve(self, recon) -> np.ndarray:
        """The reconstruction's estimate (n_state,), ppm."""
        return recon.solve()


class EstimatedBackground:
    """The background as one more unknown, estimated jointly with the plume.

    The joint problem ``min_x,b ||y - b L - M x||^2 / sigma^2 + prior(x)``, x >= 0, is
    solved by block-coordinate descent (alternating exact minimisations, each of which
    lowers the joint objective): for fixed ``b`` the reconstruction's own solve, for fixed
    ``x`` the least-squares ``b = L^T (y - M x) / L^T L``. It starts from above, at the
    lowest reading per metre, ``min y / L``: a beam that misses the plume reads ``b L``
    and every other reads more, so it bounds ``b`` from above (up to noise). From above
    the plume cannot absorb the excess (it would have to be negative where there is no
    gas), so the descent walks ``b`` down to where the residual balances; from below a
    smooth plume would absorb the deficit as a uniform offset and ``b`` would stall.
    At most :attr:`STEPS` alternations per solve; the mission solves after every beam or
    batch, so the estimate keeps converging as the beams come.
    """

    STEPS = 5
    TOL_PPM = 1e-6

    def __init__(self, start_ppm: float | None = None):
        self.ppm = start_ppm
        """The current estimate of the background, ppm (None before the first reading)."""
        self._y: list[float] = []
        self._len: list[float] = []

    def add(self, recon, row, value_ppm_m: float, length_m: float) -> None:
        self._y.append(float(value_ppm_m))
        self._len.append(float(length_m))
        per_m = value_ppm_m / length_m
        if self.ppm is None or per_m < self.ppm:
            self._reset(recon, per_m, pending=1)
        recon.add(row, value_ppm_m - self.ppm * length_m)

    def _reset(self, recon, ppm: float, pending: int = 0) -> None:
        self.ppm = float(ppm)
        n = len(self._y) - pending
        if n > 0:
            y, length = np.asarray(self._y[:n]), np.asarray(self._len[:n])
            recon.set_values(y - self.ppm * length)

    def solve(self, recon) -> np.ndarray:
        x = recon.solve()
        if not self._y:
            return x
        y, length = np.asarray(self._y), np.asarray(self._len)
        for _ in range(self.STEPS):
            resid = y - recon.matrix() @ x
            ppm = max(float(length @ resid / (length @ length)), 0.0)
            if abs(ppm - self.ppm) <= self.TOL_PPM:
                break
            self._reset(recon, ppm)
            x = recon.solve()
        return x


def make_background(sensor_cfg):
    """The background policy of a ``sensor`` config section."""
    if sensor_cfg.background == "estimate":
        return EstimatedBackground()
    return KnownBackground(sensor_cfg.background_ppm)
