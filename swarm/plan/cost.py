"""The exploration heuristic K (docs/method.md §5, eqs. 3.4 and 3.5).

For a candidate (one beam, or a pattern of beams) crossing voxels i = 1..n in total:

    K   = sum_i c / (C_i + 1) / n  +  d * D  +  sum_i m * M_i / n
    K_v = K + sum_i v / (V_i + 1) / n

C_i is the current estimate (clipped at 0, since LSQR may return slightly negative values)
in units of ``concentration_ppm``: the thesis tuned its weights on plumes of peak 1, so the
estimate in ppm is divided by the peak those weights were tuned for (``cost.concentration_ppm``,
the thesis spheres' 1000 ppm at the default ``scenario.peak_ppm``),
M_i the number of beams that crossed voxel i (measured or already planned), V_i the
estimate's variance and D the rover's distance to the candidate's start (beam start or
pattern centre). The lowest K wins.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # annotations only (a vehicle agent imports this module: swarm/beams.py)
    import scipy.sparse as sp


@dataclass(frozen=True)
class CostWeights:
    """Weights of the heuristic; the thesis implementation's values by default."""

    c: float = 3000.0
    d: float = 0.2
    m: float = 2.0
    v: float = 0.0
    concentration_ppm: float = 1.0
    """The concentration C_i is counted in, ppm (module docstring)."""


def voxel_weights(w: CostWeights, estimate: np.ndarray, crossings: np.ndarray,
                  variance: np.ndarray | None = None) -> np.ndarray:
    """Per-voxel summand of K (n_state,): ``c/(C+1) + m*M [+ v/(V+1)]``."""
    conc = np.maximum(estimate, 0.0)
    if w.concentration_ppm != 1.0:
        conc = conc / w.concentration_ppm
    out = w.c / (conc + 1.0) + w.m * crossings
    if w.v and variance is not None:
        out = out + w.v / (variance + 1.0)
    return out


def candidate_costs(incidence: sp.csr_matrix, groups: sp.csr_matrix | None,
                    n_crossed: np.ndarray, distance_m: np.ndarray,
                    weights: np.ndarray, d: float) -> np.ndarray:
    """K for every candidate in one sparse product.

    Parameters
    ----------
    incidence : (B, n_state) csr
        1 where beam b crosses state voxel i.
    groups : (G, B) csr or None
        1 where beam b belongs to candidate g; None when every beam is its own candidate.
    n_crossed : (G,) float
        Voxels crossed by each candidate in total, n in eq. 3.4.
    distance_m : (G,) float
        D for each candidate, metres.
    weights : (n_state,) float
        From :func:`voxel_weights`.
    d : float
        Distance weight.

    Returns
    -------
    (G,) float
    """
    per_beam = incidence @ weights
    per_group = per_beam if groups is None else groups @ per_beam
    return per_group / n_crossed + d * distance_m
