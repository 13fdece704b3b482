"""The voxel world: obstacle map, free space and the mission frame.

Frames and units (the one home for these facts)
-----------------------------------------------
* **Mission frame**: local ENU in metres, origin at the map's lower-left corner
  (south-west, ground level), x east, y north, z up.
* **Voxel index** ``(ix, iy, iz)``: voxel ``(ix, iy, iz)`` spans
  ``[ix*h, (ix+1)*h) x [iy*h, (iy+1)*h) x [iz*h, (iz+1)*h)`` with edge ``h`` (m).
  Grid arrays are stored ``[iz, iy, ix]`` in C order, so ``array.ravel()`` yields the
  thesis' voxel number ``e = ix + NX*(iy + NY*iz)``.
* **Map image**: 8-bit grayscale, 0.1 m per pixel, gray value / 10 = obstacle height in
  metres, origin top-left with image rows pointing south. :func:`heights_from_image`
  flips the rows so that row 0 is the southern edge (y = 0).
* MAVLink's NED frame is converted at the driver edge only.
* **Concentration**: ppm (by volume) above the ambient background, the state vector and
  every estimate, truth and plot of it. **Reading** (beam value): ppm·m, the column a
  TDLAS reports, background included. **Background**: ppm (:data:`UNITS`).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarm.errors import InputError

MAP_PIXEL_M = 0.1
"""Edge of one map pixel, metres (thesis: 200 x 200 px for 20 m x 20 m)."""
GRAY_PER_M = 10.0
"""Gray value per metre of obstacle height (thesis: gray / 10 = height in m)."""
CONCENTRATION_UNIT = "ppm"
COLUMN_UNIT = "ppm·m"
UNITS = {"concentration": f"{CONCENTRATION_UNIT} above background", "value": f"{COLUMN_UNIT} (background included)",
         "background": CONCENTRATION_UNIT, "position": "m (mission frame, ENU)", "time": "s (mission clock)"}
"""The units of the run folder's figures (summary.json ``units``; beams.csv's note)."""


def heights_from_image(gray: np.ndarray) -> np.ndarray:
    """Obstacle heights in the mission frame from a map image.

    Parameters
    ----------
    gray : (H, W) uint8
        Image rows top (north) to bottom (south).

    Returns
    -------
    (H, W) float64
        Heights in metres, row 0 = southern edge (y up).
    """
    return np.flipud(gray.astype(np.float64) / GRAY_PER_M)


def image_from_heights(heights_m: np.ndarray) -> np.ndarray:
    """Inverse of :func:`heights_from_image`: (H, W) metres, y up -> uint8 image, y down."""
    gray = np.rint(np.asarray(heights_m) * GRAY_PER_M)
    if gray.min() < 0 or gray.max() > 255:
        raise ValueError("obstacle heights must lie in 0 .. 25.5 m to fit an 8-bit map")
    return np.flipud(gray.astype(np.uint8))


def load_map_png(path: Path, expected_px: tuple[int, int]) -> np.ndarray:
    """Read a map PNG and return heights (m, y up), checking size and mode.

    Parameters
    ----------
    path : Path
        8-bit grayscale PNG (PIL mode ``L``).
    expected_px : (rows, cols)
        Expected image size in pixels, from the world size and 0.1 m/px.
    """
    try:
        data = Path(path).read_bytes()
        gray = _gray_png(data)
        if gray is not None:
            mode, size = "L", (gray.shape[1], gray.shape[0])
        else:  # another kind of PNG, or not one: Pillow reads it or says why not
            from PIL import Image

            with Image.open(path) as img:
                img.load()
                mode, size = img.mode, img.size
                gray = np.asarray(img)
    except FileNotFoundError:
        raise InputError(f"map {path}: file not found") from None
    except (OSError, ValueError, zlib.error) as exc:
        raise InputError(f"map {path}: not a readable PNG ({exc})") from None
    if mode != "L":
        raise InputError(f"map {path}: image mode {mode!r}, expected 8-bit grayscale 'L'")
    rows, cols = expected_px
    if size != (cols, rows):
        raise InputError(
            f"map {path}: {size[0]}x{size[1]} px, expected {cols}x{rows} px "
            f"(world size at {MAP_PIXEL_M} m/px)"
        )
    return heights_from_image(gray)


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _gray_png(data: bytes) -> np.ndarray | None:
    """The pixels (rows, cols) uint8 of an 8-bit grayscale, non-interlaced PNG, the maps'
    format (PNG specification, W3C 2003, sections 5, 9 and 11.2.2); None for any other PNG
    or file, which Pillow then reads. Every chunk's CRC is checked; a damaged file raises
    ValueError. Reading the maps without Pillow keeps it (2.3 MB) out of every vehicle process."""
    if data[:8] != _PNG_SIGNATURE:
        return None
    pos, header, idat = 8, None, []
    while True:
        if pos + 12 > len(data):
            raise ValueError("file ends before the IEND chunk")
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body, crc = data[pos + 8:pos + 8 + n], data[pos + 8 + n:pos + 12 + n]
        if len(crc) != 4 or zlib.crc32(kind + body) != struct.unpack(">I", crc)[0]:
            raise ValueError(f"chunk {kind.decode('latin-1')!r} damaged (CRC)")
        if kind == b"IHDR" and n == 13:
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
        pos += 12 + n
    if header is None:
        raise ValueError("no IHDR chunk")
    width, height, depth, colour, _, _, interlace = header
    if (depth, colour, interlace) != (8, 0, 0):
        return None
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), np.uint8)
    if raw.size != height * (width + 1):
        raise ValueError(f"{raw.size} bytes of image data, expected {height * (width + 1)}")
    lines = raw.reshape(height, width + 1).astype(np.int64)
    out = np.empty((height, width), np.uint8)
    up = np.zeros(width, np.int64)
    for r in range(height):
        kind, line = int(lines[r, 0]), lines[r, 1:]
        if kind == 0:
            cur = line
        elif kind == 1:     # Sub: each byte adds the reconstructed one to its left
            cur = np.cumsum(line) & 0xFF
        elif kind == 2:     # Up
            cur = (line + up) & 0xFF
        elif kind in (3, 4):  # Average, Paeth: each byte needs the one to its left
            cur = np.array(_unfilter_left(kind, line.tolist(), up.tolist()), np.int64)
        else:
            raise ValueError(f"row {r}: filter type {kind}, expected 0-4")
        out[r] = cur
        up = cur
    return out


def _unfilter_left(kind: int, line: list, up: list) -> list:
    """PNG filter 3 (Average) or 4 (Paeth) undone for one row of one-byte pixels."""
    out, left, corner = [], 0, 0
    for x, b in zip(line, up):
        if kind == 3:
            v = (x + (left + b) // 2) & 0xFF
        else:
            p = left + b - corner
            pa, pb, pc = abs(p - left), abs(p - b), abs(p - corner)
            v = (x + (left if pa <= pb and pa <= pc else b if pb <= pc else corner)) & 0xFF
        out.append(v)
        left, corner = v, b
    return out


def load_plume_npy(path: Path, shape: tuple[int, int, int]) -> np.ndarray:
    """Read a ground-truth plume and return it on a grid of ``shape`` = (nz, ny, nx).

    The file holds a float array indexed ``[iz, iy, ix]`` with cubic cells covering the
    whole area; when its resolution differs from the world's, it is sampled at the world's
    voxel centres (nearest cell).
    """
    try:
        arr = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise InputError(f"plume {path}: file not found") from None
    except (OSError, ValueError) as exc:
        raise InputError(f"plume {path}: not a NumPy .npy array ({exc})") from None
    if arr.ndim != 3 or not np.issubdtype(arr.dtype, np.number):
        raise InputError(f"plume {path}: array of shape {arr.shape} and dtype {arr.dtype}, "
                         f"expected a numeric 3-D array [z, y, x]")
    ratios = np.array(arr.shape, float) / np.array(shape, float)
    if not np.allclose(ratios, ratios[0]):
        raise InputError(
            f"plume {path}: shape {arr.shape}, expected {shape} [z, y, x] or a uniform "
            f"multiple/fraction of it (cubic cells over the whole area)"
        )
    arr = arr.astype(np.float64)
    if not np.isfinite(arr).all() or arr.min() < 0:
        raise InputError(f"plume {path}: values must be finite and >= 0")
    if arr.shape == shape:
        return arr
    idx = [np.minimum(((np.arange(n) + 0.5) * r).astype(int), m - 1)
           for n, r, m in zip(shape, ratios, arr.shape)]
    return arr[np.ix_(*idx)]


@dataclass(frozen=True)
class World:
    """Voxel world with obstacles, free space for each vehicle kind and the state vector.

    Attributes
    ----------
    shape : (nz, ny, nx)
        Voxel counts.
    voxel_m : float
        Voxel edge, metres.
    heights_m : (ny_px, nx_px) float
        Obstacle heights at map resolution, metres, row 0 = south.
    occupied : (nz, ny, nx) bool
        Voxels at least partly filled by an obstacle (not part of the state vector).
    ugv_free : (ny, nx) bool
        Ground cells the rover may occupy.
    uav_free : (nz, ny, nx) bool
        Voxels the drone may occupy (free and at or above ``uav_min_layer``).
    state_of_voxel : (nz*ny*nx,) int
        Column in the state vector of each voxel number, -1 for occupied voxels.
    voxel_of_state : (n_state,) int
        Voxel number of each state entry.
    """

    shape: tuple[int, int, int]
    voxel_m: float
    heights_m: np.ndarray
    occupied: np.ndarray
    ugv_free: np.ndarray
    uav_free: np.ndarray
    state_of_voxel: np.ndarray
    voxel_of_state: np.ndarray

    @property
    def n_state(self) -> int:
        return int(self.voxel_of_state.size)

    @property
    def size_m(self) -> tuple[float, float, float]:
        """Area extent (x, y, z), metres."""
        nz, ny, nx = self.shape
        return (nx * self.voxel_m, ny * self.voxel_m, nz * self.voxel_m)

    def centre_m(self, ijk: np.ndarray) -> np.ndarray:
        """Voxel centres in the mission frame.

        Parameters
        ----------
        ijk : (..., 3) int
            Voxel indices (ix, iy, iz).

        Returns
        -------
        (..., 3) float
            Centres (x, y, z), metres.
        """
        return (np.asarray(ijk, dtype=np.float64) + 0.5) * self.voxel_m

    def voxel_of(self, xyz_m: np.ndarray) -> np.ndarray:
        """Voxel index (ix, iy, iz) containing each point (..., 3) in metres, clipped to the grid."""
        nz, ny, nx = self.shape
        ijk = np.floor(np.asarray(xyz_m, dtype=np.float64) / self.voxel_m).astype(np.int64)
        return np.clip(ijk, 0, np.array([nx - 1, ny - 1, nz - 1]))

    def flat(self, ijk: np.ndarray) -> np.ndarray:
        """Voxel number e = ix + nx*(iy + ny*iz) of (..., 3) indices."""
        nz, ny, nx = self.shape
        ijk = np.asarray(ijk)
        return ijk[..., 0] + nx * (ijk[..., 1] + ny * ijk[..., 2])

    def truth_state(self, plume: np.ndarray) -> np.ndarray:
        """Ground-truth plume (nz, ny, nx) restricted to the state vector (n_state,)."""
        return plume.ravel()[self.voxel_of_state]

    def neighbourhood_max(self, values: np.ndarray) -> np.ndarray:
        """The largest of ``values`` (n_state,) over each state voxel's 3 x 3 x 3 neighbourhood
        of state voxels (itself included; obstacles count as 0), (n_state,)."""
        grid = np.zeros(self.shape)
        grid.reshape(-1)[self.voxel_of_state] = values
        pad = np.pad(grid, 1)
        out = grid.copy()
        nz, ny, nx = self.shape
        for dz in range(3):
            for dy in range(3):
                for dx in range(3):
                    np.maximum(out, pad[dz:dz + nz, dy:dy + ny, dx:dx + nx], out=out)
        return out.reshape(-1)[self.voxel_of_state]


def build_world(heights_m: np.ndarray, size_m: tuple[float, float, float], voxel_m: float,
                uav_min_layer: int = 1) -> World:
    """Voxelise a height map.

    Parameters
    ----------
    heights_m : (ny_px, nx_px) float
        Obstacle heights, metres, row 0 = south, 0.1 m per pixel.
    size_m : (x, y, z)
        Area extent, metres; each must be a whole number of voxels.
    voxel_m : float
        Voxel edge, metres; a whole number of map pixels.
    uav_min_layer : int
        Lowest voxel layer the drone may use (1 = one voxel above ground).
    """
    factor = voxel_m / MAP_PIXEL_M
    if abs(factor - round(factor)) > 1e-9 or round(factor) < 1:
        raise InputError(f"world.voxel_m: {voxel_m}, expected a multiple of the map's "
                         f"{MAP_PIXEL_M} m pixel")
    factor = int(round(factor))
    counts = []
    for axis, extent in zip("xyz", size_m):
        n = extent / voxel_m
        if abs(n - round(n)) > 1e-9 or round(n) < 1:
            raise InputError(f"world.size_m: {axis} = {extent} m is not a whole number of "
                             f"{voxel_m} m voxels")
        counts.append(int(round(n)))
    nx, ny, nz = counts
    if heights_m.shape != (ny * factor, nx * factor):
        raise InputError(f"map: {heights_m.shape[1]}x{heights_m.shape[0]} px, expected "
                         f"{nx * factor}x{ny * factor} px")
    column_max = heights_m.reshape(ny, factor, nx, factor).max(axis=(1, 3))
    bottoms = np.arange(nz)[:, None, None] * voxel_m
    occupied = column_max[None, :, :] > bottoms + 1e-9
    ugv_free = ~occupied[0]
    uav_free = ~occupied.copy()
    uav_free[:uav_min_layer] = False
    voxel_of_state = np.flatnonzero(~occupied.ravel())
    state_of_voxel = np.full(occupied.size, -1, dtype=np.int64)
    state_of_voxel[voxel_of_state] = np.arange(voxel_of_state.size)
    return World((nz, ny, nx), float(voxel_m), heights_m, occupied, ugv_free, uav_free,
                 state_of_voxel, voxel_of_state)


@dataclass(frozen=True)
class PoseEnu:
    """A vehicle pose in the mission frame: position (m, ENU) and yaw (rad, 0 = east, CCW)."""

    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float

    @property
    def pos_m(self) -> tuple[float, float, float]:
        return (self.x_m, self.y_m, self.z_m)
