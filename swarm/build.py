"""Composition of the core from a config: world, truth, graphs, planner, mission.

Everything that can be wrong with the input is checked here, before any run folder exists.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from swarm.config import SimConfig
from swarm.errors import InputError
from swarm.estimate import Reconstruction
from swarm.mission import Mission
from swarm.plan.cost import CostWeights
from swarm.plan.paths import GridGraph
from swarm.plan.patterns import PatternSpec
from swarm.plan.strategies import BeamPlanner, Orderer, PatternPlanner, RandomPlanner
from swarm.world import MAP_PIXEL_M, World, build_world, load_map_png, load_plume_npy


@dataclass(frozen=True)
class Setup:
    """A validated, ready-to-run mission description."""

    cfg: SimConfig
    world: World
    truth: np.ndarray
    """(n_state,) ground-truth concentration."""
    ugv_graph: GridGraph
    uav_graph: GridGraph
    pairs: list[tuple[str, str, np.ndarray, np.ndarray]]
    """(ugv_id, uav_id, ugv_start_m, uav_home_m) per pair; the drone's home is the hover
    point above its launch pad, in its lowest layer."""
    planner: object


def vehicle_starts(world: World, cfg: SimConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """Start positions (ugv_m, uav_home_m) of every pair."""
    n = cfg.fleet.pairs
    layer = cfg.world.uav_min_layer
    if cfg.fleet.ugv_starts_m is not None:
        if len(cfg.fleet.ugv_starts_m) != n:
            raise InputError(f"fleet.ugv_starts_m: {len(cfg.fleet.ugv_starts_m)} positions, "
                             f"expected one per pair ({n})")
        cells = [world.voxel_of([x, y, 0.0])[:2] for x, y in cfg.fleet.ugv_starts_m]
        for (x, y), c in zip(cfg.fleet.ugv_starts_m, cells):
            if not (world.ugv_free[c[1], c[0]] and world.uav_free[layer, c[1], c[0]]):
                raise InputError(f"fleet.ugv_starts_m: ({x}, {y}) is not a free ground cell "
                                 f"with free air above it")
    else:
        ny, nx = world.ugv_free.shape
        ok = world.ugv_free & world.uav_free[layer]
        # south edge first, every other cell, then the rows above it
        order = [(ix, iy) for iy in range(ny) for ix in range(nx) if ok[iy, ix]]
        spaced = [c for c in order if (c[0] % 2 == 1 and c[1] % 2 == 1)]
        if len(spaced) < n:
            raise InputError(f"fleet.pairs: {n} pairs, but the map has room for only "
                             f"{len(spaced)} start positions")
        cells = [np.array(c) for c in spaced[:n]]
    return [(world.centre_m([c[0], c[1], 0]), world.centre_m([c[0], c[1], layer])) for c in cells]


def _reachable(graph: GridGraph, node: int) -> np.ndarray:
    d = graph.distances([node])[0]
    return np.isfinite(d).reshape(graph.shape)


def build(cfg: SimConfig) -> Setup:
    """Load the scenario and build every core object the config names."""
    sx, sy, sz = cfg.world.size_m
    px = (int(round(sy / MAP_PIXEL_M)), int(round(sx / MAP_PIXEL_M)))
    heights = load_map_png(cfg.scenario.map_path(), px)
    world = build_world(heights, cfg.world.size_m, cfg.world.voxel_m, cfg.world.uav_min_layer)
    if cfg.world.uav_min_layer >= world.shape[0]:
        raise InputError(f"world.uav_min_layer: {cfg.world.uav_min_layer}, expected below the "
                         f"{world.shape[0]} layers of the area")
    plume = load_plume_npy(cfg.scenario.plume_path(), world.shape)
    truth = world.truth_state(plume)
    if not np.any(truth > 0):
        raise InputError(f"plume {cfg.scenario.plume_path()}: no gas in any free voxel")
    starts = vehicle_starts(world, cfg)
    # restrict free space to what the vehicles can reach from their starts
    g0 = GridGraph(world.ugv_free, world.voxel_m)
    a0 = GridGraph(world.uav_free, world.voxel_m)
    u_ijk, a_ijk = world.voxel_of(starts[0][0]), world.voxel_of(starts[0][1])
    ugv_free = world.ugv_free & _reachable(g0, g0.node((u_ijk[1], u_ijk[0])))
    uav_free = world.uav_free & _reachable(a0, a0.node((a_ijk[2], a_ijk[1], a_ijk[0])))
    world = replace(world, ugv_free=ugv_free, uav_free=uav_free)
    ugv_graph = GridGraph(ugv_free, world.voxel_m)
    uav_graph = GridGraph(uav_free, world.voxel_m)
    planner = make_planner(cfg, world, ugv_graph, uav_graph)
    pairs = [(f"ugv{i}", f"uav{i}", g, a) for i, (g, a) in enumerate(starts)]
    return Setup(cfg, world, truth, ugv_graph, uav_graph, pairs, planner)


def make_planner(cfg: SimConfig, world: World, ugv_graph: GridGraph, uav_graph: GridGraph):
    s, rc = cfg.strategy, cfg.reconstruction
    weights = CostWeights(cfg.cost.c, cfg.cost.d, cfg.cost.m, cfg.cost.v)
    orderer = Orderer(world, ugv_graph, uav_graph, s.ordering, cfg.ugv.speed_mps, cfg.uav.speed_mps)
    if s.kind == "random":
        return RandomPlanner(world, rc.traversal, cfg.sensor.max_range_m)
    if s.kind == "pattern":
        specs = [PatternSpec.parse(n) for n in s.patterns]
        nz, ny, nx = world.shape
        for spec in specs:
            if spec.height >= nz or 2 * spec.xr + 1 > nx or 2 * spec.yr + 1 > ny:
                raise InputError(
                    f"strategy.patterns: {spec.name} does not fit the area: expected height "
                    f"< {nz} and radii with 2r+1 <= {nx} (x) / {ny} (y) voxels")
        try:
            return PatternPlanner(world, specs, weights, orderer, rc.traversal, cfg.sensor.max_range_m)
        except ValueError as exc:
            raise InputError(f"strategy.patterns: {exc}") from None
    layer = s.layer
    if layer is not None and not (cfg.world.uav_min_layer <= layer < world.shape[0]):
        raise InputError(f"strategy.layer: {layer}, expected {cfg.world.uav_min_layer} .. "
                         f"{world.shape[0] - 1}")
    n = 1 if s.kind == "best_beam" else s.n
    try:
        return BeamPlanner(world, weights, orderer, rc.traversal, cfg.sensor.max_range_m, n, layer)
    except ValueError as exc:
        raise InputError(f"strategy: {exc}") from None


def make_mission(setup: Setup, rng: np.random.Generator) -> Mission:
    cfg = setup.cfg
    recon = Reconstruction(setup.world.n_state, cfg.reconstruction.r, cfg.reconstruction.atol,
                           cfg.reconstruction.btol, cfg.reconstruction.iter_lim)
    return Mission(setup.world, setup.planner, recon, cfg.beams, setup.pairs, rng,
                   cfg.reconstruction.traversal, cfg.sensor.max_range_m, cfg.cost.v > 0)
