"""Measuring patterns (docs/method.md §6), named ``<pattern>_<height>_<y-radius>_<x-radius>``.

All geometry is in voxel indices relative to the pattern centre ``(cx, cy)`` on the ground;
the rover stays in the ground layer (iz = 0) and ``height`` is the drone's voxel layer.

* hourglass (9 beams): rover at the 4 corners, 4 edge midpoints and the centre of the
  rectangle ``cx +- xr, cy +- yr``; drone at the point-mirrored position in layer ``height``,
  so every beam crosses the centre column.
* cross (5 beams): the hourglass without its 4 diagonal beams.
* inverted_pyramid (4 beams): rover at the centre, drone at the 4 top corners.
* pyramid (4 beams): drone at the top centre, rover at the 4 ground corners.
* cube: rover at the centre; the drone visits every voxel of the ceiling (layer
  ``height``) and of the 4 side walls in layers 1 .. height-1 of the box
  ``cx +- xr, cy +- yr``: ``(2xr+1)(2yr+1) + 4(xr+yr)(height-1)`` beams
  (73 for cube_9_1_1, as in the thesis).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

KINDS = ("hourglass", "cross", "inverted_pyramid", "pyramid", "cube")
_NAME = re.compile(r"^(%s)_(\d+)_(\d+)_(\d+)$" % "|".join(KINDS))


@dataclass(frozen=True)
class PatternSpec:
    """One pattern kind at one size."""

    kind: str
    height: int
    yr: int
    xr: int

    @property
    def name(self) -> str:
        return f"{self.kind}_{self.height}_{self.yr}_{self.xr}"

    @classmethod
    def parse(cls, name: str) -> "PatternSpec":
        """Parse ``<kind>_<height>_<yr>_<xr>``; raises ValueError naming the expected form."""
        m = _NAME.match(name)
        if not m:
            raise ValueError(f"pattern {name!r}, expected <kind>_<height>_<yr>_<xr> with kind "
                             f"one of {', '.join(KINDS)}, e.g. hourglass_9_4_4")
        spec = cls(m.group(1), int(m.group(2)), int(m.group(3)), int(m.group(4)))
        if spec.height < 1 or spec.yr < 1 or spec.xr < 1:
            raise ValueError(f"pattern {name!r}: height and radii must be >= 1")
        return spec

    def offsets(self) -> tuple[np.ndarray, np.ndarray]:
        """Beam ends relative to the centre.

        Returns
        -------
        ugv : (P, 3) int
            Rover (dx, dy, iz) with iz = 0.
        uav : (P, 3) int
            Drone (dx, dy, iz).
        """
        xr, yr, h = self.xr, self.yr, self.height
        if self.kind in ("hourglass", "cross"):
            ab = [(a, b) for b in (-1, 0, 1) for a in (-1, 0, 1)
                  if self.kind == "hourglass" or a * b == 0]
            ugv = [(a * xr, b * yr, 0) for a, b in ab]
            uav = [(-a * xr, -b * yr, h) for a, b in ab]
        elif self.kind == "inverted_pyramid":
            corners = [(a * xr, b * yr) for b in (-1, 1) for a in (-1, 1)]
            ugv = [(0, 0, 0)] * 4
            uav = [(x, y, h) for x, y in corners]
        elif self.kind == "pyramid":
            corners = [(a * xr, b * yr) for b in (-1, 1) for a in (-1, 1)]
            ugv = [(x, y, 0) for x, y in corners]
            uav = [(0, 0, h)] * 4
        else:  # cube
            uav = [(x, y, h) for y in range(-yr, yr + 1) for x in range(-xr, xr + 1)]
            ring = [(x, y) for y in range(-yr, yr + 1) for x in range(-xr, xr + 1)
                    if abs(x) == xr or abs(y) == yr]
            uav += [(x, y, z) for z in range(h - 1, 0, -1) for x, y in ring]
            ugv = [(0, 0, 0)] * len(uav)
        return np.array(ugv, dtype=np.int64), np.array(uav, dtype=np.int64)


def place(spec: PatternSpec, ugv_free: np.ndarray, uav_free: np.ndarray):
    """Every placement of a pattern whose beam ends are all in free space.

    Parameters
    ----------
    spec : PatternSpec
    ugv_free : (ny, nx) bool
    uav_free : (nz, ny, nx) bool

    Returns
    -------
    centres : (G, 2) int
        Pattern centres (cx, cy).
    ugv : (G, P, 3) int
        Rover voxel indices (ix, iy, iz).
    uav : (G, P, 3) int
        Drone voxel indices.
    """
    nz, ny, nx = uav_free.shape
    ugv_off, uav_off = spec.offsets()
    cy, cx = np.mgrid[0:ny, 0:nx]
    centres = np.stack([cx.ravel(), cy.ravel()], axis=1)
    base = np.concatenate([centres, np.zeros((len(centres), 1), np.int64)], axis=1)
    ugv = base[:, None, :] + ugv_off[None]
    uav = base[:, None, :] + uav_off[None]
    inside = ((ugv >= 0) & (ugv < [nx, ny, 1])).all(axis=(1, 2)) & \
             ((uav >= 0) & (uav < [nx, ny, nz])).all(axis=(1, 2))
    ugv, uav, centres = ugv[inside], uav[inside], centres[inside]
    ok = ugv_free[ugv[..., 1], ugv[..., 0]].all(axis=1) & \
        uav_free[uav[..., 2], uav[..., 1], uav[..., 0]].all(axis=1)
    return centres[ok], ugv[ok], uav[ok]
