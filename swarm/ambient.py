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
        recon.add(row, value_ppm_m - self.ppm * length_m if self.ppm else value_ppm_m, value_ppm_m)

    def refresh(self, recon) -> None:
        """Bring ``recon``'s values up to date with the background (known: they are)."""


class EstimatedBackground:
    """The background as one more unknown, estimated from the readings per metre.

    A beam that misses the plume reads ``b L`` (plus noise), every other one more, so the
    readings per metre ``y / L`` are bounded below by ``b``; the estimate is their
    :attr:`QUANTILE` quantile (robust to the noise of a single low reading), re-taken at
    every refresh (before the mission core solves or plans), and the reconstruction is
    given ``y - b L``. It needs that fraction of beams to miss the plume, which a survey of
    a plume smaller than its area gives.

    Why not the joint least-squares fit: a beam's row sums to its length (``L = M 1``),
    so ``b`` is exactly a uniform plume to the data, and only the prior separates them.
    Block-coordinate descent on the joint objective did not: for a true 5 ppm over 120
    random beams of the centred sphere it ran off to 52 ppm under Tikhonov (whose
    ``r I`` penalises the uniform plume more than the free ``b``) and stalled at 0 under
    the smooth prior (which does not penalise a uniform plume).
    """

    QUANTILE = 0.05

    def __init__(self):
        self.ppm: float | None = None
        """The current estimate of the background, ppm (None before the first reading)."""
        self._y: list[float] = []
        self._len: list[float] = []

    def add(self, recon, row, value_ppm_m: float, length_m: float) -> None:
        self._y.append(float(value_ppm_m))
        self._len.append(float(length_m))
        recon.add(row, value_ppm_m - (self.ppm or 0.0) * length_m, value_ppm_m)

    def refresh(self, recon) -> None:
        """Re-take the quantile over every reading so far and re-subtract it from all."""
        if self._y:
            y, length = np.asarray(self._y), np.asarray(self._len)
            ppm = max(float(np.quantile(y / length, self.QUANTILE)), 0.0)
            if ppm != self.ppm or recon.n_beams != len(y):
                self.ppm = ppm
                recon.set_values(y - ppm * length)


def make_background(sensor_cfg):
    """The background policy of a ``sensor`` config section."""
    if sensor_cfg.background == "estimate":
        return EstimatedBackground()
    return KnownBackground(sensor_cfg.background_ppm)
