"""The leak plumes behave like Gaussian plumes: peak at the source, decay downwind, spread by
stability class, a reflecting ground, and they lie where their docstring says."""

import math

import numpy as np
import pytest

from sim.leaks import (FLOOR, LEAKS, SUB, cell_average, concentration_per_emission, sigmas_m,
                       virtual_distances_m)
from sim.scenarios import AREA_M, map_heights, plume
from swarm.config import MAPS
from swarm.world import build_world

# one worker runs this module: computing the three leak plumes (the module's fixture) takes
# seconds of CPU, which every worker that ran a test of it would spend again
pytestmark = pytest.mark.xdist_group("leaks")

SHAPE = (10, 20, 20)
Z, Y, X = np.meshgrid(*[np.arange(n) + 0.5 for n in SHAPE], indexing="ij")  # 1 m cell centres


@pytest.fixture(scope="module")
def plumes():
    return {name: plume(name) for name in LEAKS}


def _frame(leak):
    """Unit vectors along and across the wind."""
    th = math.radians(leak.toward_deg)
    return np.array([math.cos(th), math.sin(th)]), np.array([-math.sin(th), math.cos(th)])


def _down_cross(leak):
    along, across = _frame(leak)
    dx, dy = X - leak.source_m[0], Y - leak.source_m[1]
    return along[0] * dx + along[1] * dy, across[0] * dx + across[1] * dy


def _weighted_rms(p, values, centre=None):
    w = p / p.sum()
    c = (w * values).sum() if centre is None else centre
    return math.sqrt((w * (values - c) ** 2).sum())


@pytest.mark.parametrize("name", list(LEAKS))
def test_leak_is_normalised_to_peak_one_with_a_support(plumes, name):
    p = plumes[name]
    assert p.shape == SHAPE and p.dtype == np.float64
    assert p.max() == 1.0 and p.min() == 0.0
    assert not np.any((p > 0) & (p < FLOOR))
    assert 0.01 < (p > 0.05).mean() < 0.5


@pytest.mark.parametrize("name", list(LEAKS))
def test_peak_voxel_is_at_the_source_and_free_in_every_map(plumes, name):
    leak, p = LEAKS[name], plumes[name]
    iz, iy, ix = np.unravel_index(np.argmax(p), p.shape)
    down, _ = _down_cross(leak)
    assert math.dist((ix + 0.5, iy + 0.5), leak.source_m[:2]) <= 2.5
    assert abs(iz + 0.5 - leak.source_m[2]) <= 1.0 and down[iz, iy, ix] > -0.5
    src = tuple(int(c) for c in leak.source_m[::-1])
    for m in MAPS:
        world = build_world(map_heights(m), AREA_M, 1.0)
        assert not world.occupied[iz, iy, ix] and not world.occupied[src], m


@pytest.mark.parametrize("name", list(LEAKS))
def test_plume_points_downwind(plumes, name):
    leak, p = LEAKS[name], plumes[name]
    w = p / p.sum()
    cx, cy = (w * X).sum() - leak.source_m[0], (w * Y).sum() - leak.source_m[1]
    assert math.hypot(cx, cy) > 3.0
    off = (math.degrees(math.atan2(cy, cx)) - leak.toward_deg + 180.0) % 360.0 - 180.0
    assert abs(off) < 5.0
    down, _ = _down_cross(leak)
    assert p[down < -1.0].max() == 0.0  # nothing upwind beyond the source's own cell


@pytest.mark.parametrize("name", list(LEAKS))
def test_concentration_decreases_downwind_along_the_centreline(plumes, name):
    leak, p = LEAKS[name], plumes[name]
    along, _ = _frame(leak)
    d = np.linspace(0.05, 40.0, 400)
    line = np.stack([leak.source_m[0] + d * along[0], leak.source_m[1] + d * along[1],
                     np.full_like(d, leak.source_m[2])], axis=-1)
    c = concentration_per_emission(line, leak)
    assert np.all(np.diff(c) < 0)
    # on the voxels: the largest value in each 3 m band across the wind (3 m so that every
    # band holds cells near the centreline; a 1 m band of a narrow plume may hold none)
    down, _ = _down_cross(leak)
    bands = [p[(down >= a) & (down < a + 3.0)].max() for a in np.arange(0.0, 16.0, 3.0)]
    assert np.all(np.diff(bands) < 0), bands


def test_stable_plume_is_lower_and_narrower_than_neutral_and_unstable(plumes):
    vertical, across, top = {}, {}, {}
    for name, leak in LEAKS.items():
        p = plumes[name]
        _, cross = _down_cross(leak)
        vertical[name] = _weighted_rms(p, Z)
        across[name] = _weighted_rms(p, cross, centre=0.0)
        top[name] = np.nonzero((p > 0.05).any(axis=(1, 2)))[0].max()
    order = ["leak_stable", "leak_neutral", "leak_unstable"]
    assert [vertical[n] for n in order] == sorted(vertical.values()) and len(set(vertical.values())) == 3
    assert [across[n] for n in order] == sorted(across.values()) and len(set(across.values())) == 3
    assert top["leak_stable"] < top["leak_unstable"]
    assert vertical["leak_unstable"] > 2 * vertical["leak_stable"]


@pytest.mark.parametrize("name", list(LEAKS))
def test_ground_reflection_raises_ground_level_concentration(name):
    leak = LEAKS[name]
    along, _ = _frame(leak)
    ground = np.array([[leak.source_m[0] + d * along[0], leak.source_m[1] + d * along[1], 0.0]
                       for d in (2.0, 5.0, 10.0)])
    with_image = concentration_per_emission(ground, leak)
    without = concentration_per_emission(ground, leak, reflect=False)
    np.testing.assert_allclose(with_image, 2 * without, rtol=1e-12)  # at z = 0 the image doubles C
    a = cell_average(leak, SHAPE, 1.0, sub=5)[0]
    b = cell_average(leak, SHAPE, 1.0, sub=5, reflect=False)[0]
    seen = a > FLOOR * a.max()
    assert np.all(a[seen] > b[seen]) and np.all(a[seen] <= 2 * b[seen])


@pytest.mark.parametrize("name", list(LEAKS))
@pytest.mark.parametrize("x_m", [3.0, 15.0])
def test_reflection_keeps_all_the_emitted_gas_above_ground(name, x_m):
    # steady state, no along-wind diffusion: u * integral of C over a crosswind plane = Q
    leak = LEAKS[name]
    along, across = _frame(leak)
    vy, vz = virtual_distances_m(leak)
    sy, sz = float(sigmas_m(x_m + vy, leak.stability)[0]), float(sigmas_m(x_m + vz, leak.stability)[1])
    h = min(sy, sz) / 20
    c, z = np.meshgrid(np.arange(-8 * sy, 8 * sy, h) + h / 2, np.arange(0.0, leak.source_m[2] + 8 * sz, h) + h / 2)
    pts = np.stack([leak.source_m[0] + x_m * along[0] + c * across[0],
                    leak.source_m[1] + x_m * along[1] + c * across[1], z], axis=-1)
    flux = lambda reflect: leak.wind_mps * concentration_per_emission(pts, leak, reflect).sum() * h * h
    assert flux(True) == pytest.approx(1.0, rel=2e-3)
    assert flux(False) < 0.99  # without the image the part below ground is lost


@pytest.mark.parametrize("name", list(LEAKS))
def test_leak_stays_mostly_in_the_area(name):
    # the gas within the distance at which the centreline leaves the area, inside the area
    leak = LEAKS[name]
    (ax, ay), _ = _frame(leak)
    exits = [((AREA_M[0] if ax > 0 else 0.0) - leak.source_m[0]) / ax,
             ((AREA_M[1] if ay > 0 else 0.0) - leak.source_m[1]) / ay]
    reach = min(t for t in exits if t > 0)
    h = 0.25
    g = np.arange(-20.0, 40.0, h) + h / 2
    x, y = np.meshgrid(g, g)
    near = ax * (x - leak.source_m[0]) + ay * (y - leak.source_m[1]) <= reach
    box = near & (x >= 0) & (x <= AREA_M[0]) & (y >= 0) & (y <= AREA_M[1])
    total = inside = 0.0
    for z in np.arange(0.0, 30.0, h) + h / 2:
        c = concentration_per_emission(np.stack([x, y, np.full_like(x, z)], axis=-1), leak)
        total += c[near].sum()
        inside += c[box].sum() if z < AREA_M[2] else 0.0
    assert inside / total > 0.9


@pytest.mark.parametrize("name", list(LEAKS))
def test_cell_averages_have_converged(name):
    leak = LEAKS[name]
    a = cell_average(leak, SHAPE, 1.0, sub=SUB)
    b = cell_average(leak, SHAPE, 1.0, sub=SUB + 6)
    assert np.abs(a / a.max() - b / b.max()).max() < 5e-3
