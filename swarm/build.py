"""Composition of the core from a config: world, graphs, planners, mission; and the truth.

Everything that can be wrong with the input is checked here, before any run folder exists.
The true plume is not part of a :class:`Setup`: only the simulated sensor, the fast
simulator and the scoring may see it, and they load it with :func:`load_truth` (a field
mission names no plume).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from typing import TYPE_CHECKING

import numpy as np

from swarm.config import LEAK_PLUMES, PLUMES, MissionConfig
from swarm.errors import InputError
from swarm.mission import BatteryBudget, Mission
from swarm.plan.cost import CostWeights
from swarm.sensors import SPECS, noise_std_ppm_m
from swarm.plan.paths import GridGraph
from swarm.plan.patterns import PatternSpec
from swarm.plan.strategies import BeamPlanner, Orderer, PatternPlanner, RandomPlanner, Travel
from swarm.world import MAP_PIXEL_M, World, build_world, load_map_png, load_plume_npy

if TYPE_CHECKING:
    from swarm.estimate import Reconstruction, SmoothReconstruction


@dataclass(frozen=True)
class Setup:
    """A validated, ready-to-run mission description."""

    cfg: MissionConfig
    world: World
    ugv_graph: GridGraph
    uav_graph: GridGraph
    ugvs: dict
    """Rover id -> start position (3,), metres."""
    uavs: dict
    """Drone id -> home (3,): the hover point above its launch pad, in its lowest layer."""
    pairs: list[tuple[str, str]]
    """Fixed (rover, drone) pairs; empty in free mode."""
    planners: dict
    """{rover id: planner} in sections mode, else {None: planner}."""
    travel: Travel
    sections: dict
    """Rover id -> (ny, nx) bool ground mask of its section (sections mode only)."""
    battery: BatteryBudget | None
    """The drones' flight-time budget as the mission core plans with it (None: unlimited)."""
    warnings: tuple[str, ...] = ()
    """What a run should be told before it starts, one line each (the config's, and a rover
    start in a pocket of the map)."""


def start_cells(world: World, cfg: MissionConfig, ground: np.ndarray | None = None) -> list[np.ndarray]:
    """Ground cells (ix, iy) to start from: one per rover, and one per drone pad. Those
    ``swarm.ugv_starts_m`` does not give are spread over the area: the first in the south-west
    corner, each next one the free cell (of every other cell) farthest from those chosen.

    ``ground`` : (ny, nx) bool or None
        Where the cells not given by ``swarm.ugv_starts_m`` may lie (:func:`build`: the
        largest region of free ground a rover can drive around in, so that no default start
        is a pocket walled in by obstacles)."""
    sw, layer = cfg.swarm, cfg.world.uav_min_layer
    ok = world.ugv_free & world.uav_free[layer]
    n = max(sw.ugvs, sw.uavs)
    if sw.ugv_starts_m is not None:
        if len(sw.ugv_starts_m) != sw.ugvs:
            raise InputError(f"swarm.ugv_starts_m: {len(sw.ugv_starts_m)} positions, "
                             f"expected one per rover ({sw.ugvs})")
        cells = []
        for x, y in sw.ugv_starts_m:
            c = world.voxel_of([x, y, 0.0])[:2]
            if not ok[c[1], c[0]]:
                raise InputError(f"swarm.ugv_starts_m: ({x}, {y}) is not a free ground cell "
                                 f"with free air above it")
            cells.append(c)
    else:
        cells = []
    ny, nx = ok.shape
    if ground is not None:
        ok = ok & ground
    # further cells on a lattice of every other cell: the first from the south-west corner,
    # each next one as far as can be from those chosen (farthest-point order), so that a
    # fleet's rovers see the area from several sides from the start instead of side by side
    spaced = np.array([(ix, iy) for iy in range(1, ny, 2) for ix in range(1, nx, 2)
                       if ok[iy, ix] and not any((c == (ix, iy)).all() for c in cells)]).reshape(-1, 2)
    if len(spaced) and len(cells) < n:
        chosen = np.array(cells, float).reshape(-1, 2)
        if not len(chosen):
            cells, chosen, spaced = [spaced[0]], spaced[:1].astype(float), spaced[1:]
        gap = np.min(np.linalg.norm(spaced[:, None, :] - chosen[None], axis=2), axis=1)
        while len(cells) < n and len(spaced):
            k = int(np.argmax(gap))    # the first of equals: deterministic
            cells.append(spaced[k])
            gap = np.minimum(np.delete(gap, k), np.linalg.norm(np.delete(spaced, k, axis=0) - spaced[k], axis=1))
            spaced = np.delete(spaced, k, axis=0)
    if len(cells) < n:
        raise InputError(f"swarm: {sw.ugvs} rovers and {sw.uavs} drones need {n} start cells, "
                         f"but the map has room for only {len(cells)}")
    return cells


def section_masks(shape_yx: tuple[int, int], n: int) -> list[np.ndarray]:
    """Split the ground into ``n`` near-square rectangular sections (row-major)."""
    ny, nx = shape_yx
    rows = max(1, int(math.floor(math.sqrt(n))))
    while n % rows:
        rows -= 1
    cols = n // rows
    ys = np.linspace(0, ny, rows + 1).round().astype(int)
    xs = np.linspace(0, nx, cols + 1).round().astype(int)
    masks = []
    for r in range(rows):
        for c in range(cols):
            m = np.zeros((ny, nx), bool)
            m[ys[r]:ys[r + 1], xs[c]:xs[c + 1]] = True
            masks.append(m)
    return masks


def load_world(cfg: MissionConfig) -> World:
    """The voxel world of the config's map."""
    sx, sy, sz = cfg.world.size_m
    px = (int(round(sy / MAP_PIXEL_M)), int(round(sx / MAP_PIXEL_M)))
    heights = load_map_png(cfg.scenario.map_path(), px)
    world = build_world(heights, cfg.world.size_m, cfg.world.voxel_m, cfg.world.uav_min_layer)
    if cfg.world.uav_min_layer >= world.shape[0]:
        raise InputError(f"world.uav_min_layer: {cfg.world.uav_min_layer}, expected below the "
                         f"{world.shape[0]} layers of the area")
    return world


def load_truth(setup: Setup, need: str | None = None) -> np.ndarray | None:
    """The true plume on the state vector, (n_state,), ppm above the background: the stored
    plume (peak 1) times ``scenario.peak_ppm``; None when the config names none
    (``scenario.plume: null``, a field mission). ``need``: what cannot do without it (the
    error then names it)."""
    return _truth(setup.cfg, setup.world, need)


def _truth(cfg: MissionConfig, world: World, need: str | None = None) -> np.ndarray | None:
    if cfg.scenario.plume is None:
        if need is not None:
            raise InputError(f"scenario.plume: null, but {need} measures a simulated plume: expected "
                             f"a plume name ({', '.join(PLUMES)}) or a .npy path")
        return None
    truth = cfg.scenario.peak_ppm * world.truth_state(load_plume_npy(cfg.scenario.plume_path(), world.shape))
    if not np.any(truth > 0):
        raise InputError(f"plume {cfg.scenario.plume_path()}: no gas in any free voxel")
    return truth


REFERENCE_BEAMS = 4000
"""Random rover-to-drone beams drawn for :func:`median_beam_ppm_m`."""


def median_beam_ppm_m(world: World, truth: np.ndarray, max_range_m: float) -> float:
    """The scale of a scenario's readings, for noise given relative to it (sensor.noise_rel).

    The median true value, ppm·m above the background, of the beams that cross the plume
    among :data:`REFERENCE_BEAMS` random beams with line of sight from a free ground cell to
    a free drone voxel (exact path lengths; a fixed random stream, the same for every
    mission and method). "Cross the plume": at least 1 % of the largest of them. Beams that
    miss it are left out, or a small leak's median would be 0, and a Gaussian leak's (whose
    tails reach most beams) a few ppm·m.

    Parameters
    ----------
    world : World
    truth : (n_state,) float
        The plume, ppm above the background (:func:`load_truth`).
    max_range_m : float
        The sensor's range, m.

    Returns
    -------
    float
        ppm·m.
    """
    from swarm.beams import beam_rows

    rng = np.random.default_rng(20260101)
    gy, gx = np.nonzero(world.ugv_free)
    az, ay, ax = np.nonzero(world.uav_free)
    g = rng.integers(len(gx), size=REFERENCE_BEAMS)
    a = rng.integers(len(ax), size=REFERENCE_BEAMS)
    rows = beam_rows(world, world.centre_m(np.stack([gx[g], gy[g], np.zeros_like(g)], axis=1)),
                     world.centre_m(np.stack([ax[a], ay[a], az[a]], axis=1)), "exact", max_range_m)
    values = (rows.rows @ truth)[rows.valid]
    crossing = values[values >= 0.01 * values.max()] if len(values) else values
    if not len(crossing) or crossing.max() <= 0:
        raise InputError(f"sensor.noise_rel: none of {REFERENCE_BEAMS} random beams from the ground to the "
                         f"drones' space crosses the plume; expected a plume the beams can reach, or "
                         f"sensor.noise_std in ppm·m")
    return float(np.median(crossing))


def vehicle_ids(cfg: MissionConfig) -> tuple[list[str], list[str]]:
    """The ids of a mission's rovers and drones (``ugv0``, ..., ``uav0``, ...), without building
    anything: what :func:`build` names them, and all that ``swarm acl`` needs."""
    return [f"ugv{i}" for i in range(cfg.swarm.ugvs)], [f"uav{j}" for j in range(cfg.swarm.uavs)]


def build(cfg: MissionConfig, planners: bool = True) -> Setup:
    """Load the map and build every core object the config names (not the truth).

    ``planners=False`` leaves the planners out (``Setup.planners`` empty): a vehicle or
    sensor agent needs the world and the vehicles, not the planner's candidates and
    priors, which cost seconds of start-up (and a restarted agent's rejoining)."""
    sc = cfg.scenario
    if sc.wind.meander_deg > 0 and sc.plume not in LEAK_PLUMES:
        raise InputError(f"scenario.wind.meander_deg {sc.wind.meander_deg:g}: only the Gaussian leak plumes "
                         f"({', '.join(LEAK_PLUMES)}) meander; expected 0 for plume {sc.plume}")
    world = load_world(cfg)
    layer = cfg.world.uav_min_layer
    g0 = GridGraph(world.ugv_free, world.voxel_m)
    largest = g0.largest_region()
    cells = start_cells(world, cfg, largest)
    # restrict free space to what the vehicles can reach from their starts
    a0 = GridGraph(world.uav_free, world.voxel_m)
    c0 = cells[0]
    ugv_free = world.ugv_free & g0.reachable(g0.node((c0[1], c0[0])))
    uav_free = world.uav_free & a0.reachable(a0.node((layer, c0[1], c0[0])))
    for i, (ix, iy) in enumerate(cells[1:cfg.swarm.ugvs], start=1):
        if not ugv_free[iy, ix]:  # only given starts can be: the default ones are in one region
            x0, y0 = world.centre_m([c0[0], c0[1], 0])[:2]
            x, y = world.centre_m([ix, iy, 0])[:2]
            raise InputError(f"swarm.ugv_starts_m: rover {i}'s start ({x:g}, {y:g}) cannot be reached from "
                             f"rover 0's ({x0:g}, {y0:g}) over free ground; expected every start in one "
                             f"connected region (the rovers plan over one)")
    warnings = list(cfg.warnings)
    if ugv_free.sum() < largest.sum():   # only given starts can be
        x0, y0 = world.centre_m([c0[0], c0[1], 0])[:2]
        warnings.append(f"swarm.ugv_starts_m: the rovers start at ({x0:g}, {y0:g}) in a region of "
                        f"{int(ugv_free.sum())} free ground cells; the map's largest has {int(largest.sum())}: "
                        "the rovers can read only from their own")
    world = replace(world, ugv_free=ugv_free, uav_free=uav_free)
    if cfg.sensor.noise_rel > 0:
        truth = _truth(cfg, world, need="sensor.noise_rel (a fraction of the simulated plume's median beam)")
        noise = cfg.sensor.noise_std + cfg.sensor.noise_rel * median_beam_ppm_m(world, truth, cfg.sensor.beam_range_m)
        cfg = cfg.model_copy(update={"sensor": cfg.sensor.model_copy(update={"noise_std": noise, "noise_rel": 0.0})})
    # all of it reachable (the usual case): the same graph, not built a second time
    ugv_graph = g0 if np.array_equal(ugv_free, g0.free) else GridGraph(ugv_free, world.voxel_m)
    uav_graph = a0 if np.array_equal(uav_free, a0.free) else GridGraph(uav_free, world.voxel_m)
    sw = cfg.swarm
    ugv_ids, uav_ids = vehicle_ids(cfg)
    ugvs = {u: world.centre_m([cells[i][0], cells[i][1], 0]) for i, u in enumerate(ugv_ids)}
    uavs = {a: world.centre_m([cells[j][0], cells[j][1], layer]) for j, a in enumerate(uav_ids)}
    pairs = [] if sw.mode == "free" else list(zip(ugv_ids, uav_ids))
    travel = Travel(world, ugv_graph, uav_graph, cfg.ugv.speed_mps, cfg.uav.speed_mps)
    sections, made = {}, {}
    if sw.mode == "sections":
        for i, mask in enumerate(section_masks(world.ugv_free.shape, sw.ugvs)):
            sub = replace(world, ugv_free=world.ugv_free & mask,
                          uav_free=world.uav_free & mask[None, :, :])
            sections[f"ugv{i}"] = mask
            if planners:
                made[f"ugv{i}"] = make_planner(cfg, sub, travel, where=f" in section {i}")
    elif planners:
        made[None] = make_planner(cfg, world, travel)
    return Setup(cfg, world, ugv_graph, uav_graph, ugvs, uavs, pairs, made, travel,
                 sections, battery_budget(cfg, uavs), tuple(warnings))


def make_planner(cfg: MissionConfig, world: World, travel: Travel, where: str = ""):
    s, rc = cfg.strategy, cfg.reconstruction
    weights = CostWeights(cfg.cost.c, cfg.cost.d, cfg.cost.m, cfg.cost.v, cfg.cost.concentration_ppm)
    orderer = Orderer(travel, s.ordering)
    try:
        if s.kind == "info":
            from swarm.plan.info import InfoPlanner

            u, a = cfg.ugv, cfg.uav
            speeds = dict(ugv_speed_mps=u.speed_mps, ugv_accel_mps2=u.accel_mps2,
                          ugv_turn_dps=u.turn_rate_dps, uav_speed_mps=a.speed_mps,
                          uav_accel_mps2=a.accel_mps2, uav_yaw_dps=a.yaw_rate_dps,
                          dwell_s=cfg.time.dwell_s)
            if rc.method != "smooth":
                raise InputError("strategy.kind: info plans with the smooth reconstruction's "
                                 "posterior, expected reconstruction.method: smooth")
            from swarm.sensors import sweep_window_s

            return InfoPlanner(world, travel, rc.traversal, cfg.sensor.beam_range_m, speeds,
                               rc.length_m, batch=s.n, seed=cfg.seed, sweep_window_s=sweep_window_s(cfg),
                               track_rate_dps=cfg.sensor.track_rate_dps, coarse_start=s.coarse_start,
                               search=s.search)
        if s.kind == "random":
            return RandomPlanner(world, rc.traversal, cfg.sensor.beam_range_m)
        if s.kind == "pattern":
            specs = [PatternSpec.parse(n) for n in s.patterns]
            nz, ny, nx = world.shape
            for spec in specs:
                if spec.height >= nz or 2 * spec.xr + 1 > nx or 2 * spec.yr + 1 > ny:
                    raise InputError(
                        f"strategy.patterns: {spec.name} does not fit the area: expected height "
                        f"< {nz} and radii with 2r+1 <= {nx} (x) / {ny} (y) voxels")
            return PatternPlanner(world, specs, weights, orderer, rc.traversal, cfg.sensor.beam_range_m)
        layer = s.layer
        if layer is not None and not (cfg.world.uav_min_layer <= layer < world.shape[0]):
            raise InputError(f"strategy.layer: {layer}, expected {cfg.world.uav_min_layer} .. "
                             f"{world.shape[0] - 1}")
        n = 1 if s.kind == "best_beam" else s.n
        return BeamPlanner(world, weights, orderer, rc.traversal, cfg.sensor.beam_range_m, n, layer)
    except InputError:
        raise
    except ValueError as exc:
        key = "strategy.patterns" if s.kind == "pattern" else "strategy"
        raise InputError(f"{key}: {exc}{where}") from None


def seeded_rngs(seed: int, n: int) -> list[np.random.Generator]:
    """Independent generators from one config seed: [0] the planner's, [1] the sensor's (the
    fast simulator's one sensor; the runtime's sensors spawn theirs from it,
    :func:`sensor_rngs`). A run is a pure function of its config."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]


def sensor_rngs(seed: int, n: int) -> list[np.random.Generator]:
    """One generator for each of the runtime's ``n`` sensors, spawned from the sensor's
    stream of :func:`seeded_rngs`."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2)[1].spawn(n)]


def pose_rngs(seed: int, n_vehicles: int) -> list[np.random.Generator]:
    """Two generators per vehicle (its GNSS error's, its hover jitter's; rovers then drones,
    sim.gnss.PoseErrors), from a third stream of the config seed, so that the planner's and
    the sensors' streams draw as they did before pose errors existed."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3)[2].spawn(2 * n_vehicles)]


def battery_budget(cfg: MissionConfig, uavs: dict) -> BatteryBudget | None:
    """The drones' flight-time budget for the mission core's estimates (None: unlimited)."""
    u = cfg.uav
    if u.flight_time_s is None:
        return None
    home_z_m = max(float(p[2]) for p in uavs.values())
    # the kinematic legs there and home also accelerate and yaw (up to half a turn)
    margin_s = 0.0 if cfg.time.model == "thesis" else 2 * (u.speed_mps / u.accel_mps2 + 180 / u.yaw_rate_dps)
    return BatteryBudget(u.flight_time_s, u.reserve_s, u.swap_s, home_z_m / u.speed_mps, margin_s)


def make_reconstruction(setup: Setup) -> Reconstruction | SmoothReconstruction:
    """The shared estimate the mission core adds every valid beam to."""
    from swarm.estimate import Reconstruction, SmoothReconstruction  # scipy: not for every agent

    cfg = setup.cfg
    rc = cfg.reconstruction
    if rc.method == "smooth":
        # the noise level the sensor's specification implies: the user does not tune it
        noise = noise_std_ppm_m(SPECS[cfg.sensor.spec], cfg.time.dwell_s, cfg.sensor.noise_std)
        return SmoothReconstruction(setup.world, noise, rc.length_m, rc.weighted,
                                    seed=cfg.seed)
    return Reconstruction(setup.world.n_state, rc.r, rc.atol, rc.btol, rc.iter_lim)


def make_mission(setup: Setup, rng: np.random.Generator | None = None) -> Mission:
    """The mission core of ``setup``: its reconstruction, planners and allocation.
    ``rng``: the planner's generator (default: from the config seed)."""
    if rng is None:
        rng = seeded_rngs(setup.cfg.seed, 2)[0]
    return Mission(setup, make_reconstruction(setup), rng)
