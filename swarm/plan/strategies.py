"""Where to measure next: random, patterns, best beam and n-best beams (docs/method.md §6).

A planner turns the current knowledge (estimate, crossing counts, vehicle positions) into a
batch of beams in visiting order. Candidate geometry is static, so each planner builds its
candidates' sparse incidence once; a decision is then one sparse product (``cost.py``) and
an argmin, never a loop over voxels.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from swarm.beams import beam_rows
from swarm.plan.cost import CostWeights, candidate_costs, voxel_weights
from swarm.plan.order import tsp_order
from swarm.plan.paths import GridGraph
from swarm.plan.patterns import PatternSpec, place
from swarm.world import World

if TYPE_CHECKING:  # imported where used (a vehicle agent imports this module: swarm/beams.py)
    import scipy.sparse as sp


@dataclass(frozen=True)
class PlannedBeam:
    """One beam to measure: where each vehicle goes, voxel centres in metres."""

    ugv_m: np.ndarray
    uav_m: np.ndarray
    pattern: str
    cols: np.ndarray
    """State voxels the beam crosses (for counting planned crossings)."""
    row: sp.csr_matrix | None = None
    """Its (1, n_state) measurement row, when the planner built one."""


@dataclass(frozen=True)
class PlanState:
    """What a planner may know when it decides.

    Attributes
    ----------
    estimate : (n_state,) float
        Current reconstruction C.
    crossings : (n_state,) float
        Beams measured or already planned through each voxel, M.
    ugv_m, uav_m : (3,) float
        Positions the batch starts from, metres.
    variance : (n_state,) float or None
        Estimate variance V, only when the weight v is non-zero.
    recon : Reconstruction or SmoothReconstruction or None
        The shared reconstruction (its measured rows and its prior), read only.
    pending : list of PlannedBeam
        Beams planned or in flight and not yet measured, for every vehicle.
    """

    estimate: np.ndarray
    crossings: np.ndarray
    ugv_m: np.ndarray
    uav_m: np.ndarray
    variance: np.ndarray | None = None
    recon: object = None
    pending: tuple = ()


class Travel:
    """Travel estimates on the vehicles' grids: geodesic (A*-equal) distance / speed.

    The thesis' time model (docs/method.md §7); the planner orders batches and the mission core
    allocates tasks with it, whatever time model the vehicles then really follow.
    """

    def __init__(self, world: World, ugv_graph: GridGraph, uav_graph: GridGraph,
                 ugv_speed_mps: float, uav_speed_mps: float):
        self.world, self.ugv_graph, self.uav_graph = world, ugv_graph, uav_graph
        self.ugv_speed, self.uav_speed = ugv_speed_mps, uav_speed_mps

    def nodes(self, ground: bool, points_m) -> np.ndarray:
        """Graph nodes of points (K, 3) in metres."""
        ijk = self.world.voxel_of(np.asarray(points_m, float).reshape(-1, 3))
        if ground:
            return np.ravel_multi_index((ijk[:, 1], ijk[:, 0]), self.ugv_graph.shape)
        return np.ravel_multi_index((ijk[:, 2], ijk[:, 1], ijk[:, 0]), self.uav_graph.shape)

    def distance_m(self, ground: bool, sources_m, targets_m) -> np.ndarray:
        """Geodesic distances (S, T) in metres between points (S, 3) and (T, 3)."""
        graph = self.ugv_graph if ground else self.uav_graph
        src, dst = self.nodes(ground, sources_m), self.nodes(ground, targets_m)
        return graph.distances(src.tolist())[:, dst]

    def distance_to_nodes_m(self, ground: bool, source_m, nodes: np.ndarray) -> np.ndarray:
        """Geodesic distances (T,) in metres from one point (3,) to graph nodes (T,) (from
        :meth:`nodes`: a caller that asks for the same targets again and again keeps them)."""
        graph = self.ugv_graph if ground else self.uav_graph
        return graph.distances(self.nodes(ground, source_m).tolist())[0][nodes]

    def ugv_s(self, a_m, b_m) -> float:
        return float(self.distance_m(True, a_m, b_m)[0, 0]) / self.ugv_speed

    def uav_s(self, a_m, b_m) -> float:
        return float(self.distance_m(False, a_m, b_m)[0, 0]) / self.uav_speed


class Orderer:
    """Orders a batch with OR-Tools over geodesic travel costs on the vehicles' grids.

    ``mode``: ``pair`` minimises the slower vehicle's travel time per move (the mission
    clock under the thesis time model); ``ugv`` solves for the rover's distance only, as the
    thesis did; ``uav`` for the drone's distance only.
    """

    def __init__(self, travel: Travel, mode: str):
        self.travel, self.mode = travel, mode

    def order(self, beams: list[PlannedBeam], ugv_m: np.ndarray, uav_m: np.ndarray) -> list[PlannedBeam]:
        if len(beams) <= 1:
            return beams
        tr = self.travel
        g = np.array([b.ugv_m for b in beams])
        a = np.array([b.uav_m for b in beams])
        du = tr.distance_m(True, np.vstack([ugv_m, g]), g)
        da = tr.distance_m(False, np.vstack([uav_m, a]), a)
        if self.mode == "ugv":
            cost = du
        elif self.mode == "uav":
            cost = da
        else:
            cost = np.maximum(du / tr.ugv_speed, da / tr.uav_speed)
        return [beams[i] for i in tsp_order(cost[0], cost[1:])]


class _Candidates:
    """Static candidate beams grouped into candidates (patterns placed, or single beams)."""

    def __init__(self, world: World, ugv_ijk: np.ndarray, uav_ijk: np.ndarray,
                 group: np.ndarray, labels: list[str], anchor_m: np.ndarray,
                 traversal: str, max_range_m: float):
        rows = beam_rows(world, world.centre_m(ugv_ijk), world.centre_m(uav_ijk), traversal,
                         max_range_m)
        keep = rows.valid
        self.ugv_m = world.centre_m(ugv_ijk[keep])
        self.uav_m = world.centre_m(uav_ijk[keep])
        self.incidence = rows.rows[keep].astype(bool).astype(np.float64).tocsr()
        self.incidence_csc = self.incidence.tocsc()
        group = group[keep]
        used, self.group = np.unique(group, return_inverse=True)
        self.labels = [labels[g] for g in used]
        self.anchor_m = anchor_m[used]
        # candidates share few distinct anchors (ground cells): measure D once per anchor
        self._anchors, self._anchor_of = np.unique(self.anchor_m[:, :2], axis=0, return_inverse=True)
        self._anchor_of = self._anchor_of.ravel()
        n_groups = len(used)
        self.singletons = n_groups == len(self.group)
        import scipy.sparse as sp

        self.groups = None if self.singletons else sp.csr_matrix(
            (np.ones(len(self.group)), (self.group, np.arange(len(self.group)))),
            shape=(n_groups, len(self.group)))
        nvox = np.asarray(self.incidence.sum(axis=1)).ravel()
        self.n_crossed = nvox if self.groups is None else self.groups @ nvox
        self.n_groups = n_groups

    def costs(self, weights: CostWeights, state: PlanState) -> np.ndarray:
        w = voxel_weights(weights, state.estimate, state.crossings, state.variance)
        dist = np.linalg.norm(self._anchors - state.ugv_m[None, :2], axis=1)[self._anchor_of]
        return candidate_costs(self.incidence, self.groups, self.n_crossed, dist, w, weights.d)

    def beams(self, g: int) -> list[PlannedBeam]:
        idx = np.flatnonzero(self.group == g) if not self.singletons else [g]
        return [PlannedBeam(self.ugv_m[b], self.uav_m[b], self.labels[g],
                            self.incidence.indices[self.incidence.indptr[b]:self.incidence.indptr[b + 1]])
                for b in idx]


class PatternPlanner:
    """Fit each pattern at every position; measure the placement with the lowest K."""

    def __init__(self, world: World, specs: list[PatternSpec], weights: CostWeights,
                 orderer: Orderer, traversal: str, max_range_m: float):
        ugv, uav, group, labels, anchors = [], [], [], [], []
        for spec in specs:
            centres, u, a = place(spec, world.ugv_free, world.uav_free)
            for c, uu, aa in zip(centres, u, a):
                g = len(labels)
                labels.append(spec.name)
                anchors.append(world.centre_m([c[0], c[1], 0]))
                ugv.append(uu)
                uav.append(aa)
                group.append(np.full(len(uu), g))
        if not labels:
            names = ", ".join(s.name for s in specs)
            raise ValueError(f"no placement of {names} fits the free space of this world")
        self.candidates = _Candidates(world, np.concatenate(ugv), np.concatenate(uav),
                                      np.concatenate(group), labels, np.array(anchors),
                                      traversal, max_range_m)
        self.weights, self.orderer = weights, orderer

    def plan(self, state: PlanState, rng: np.random.Generator, limit: int) -> list[PlannedBeam]:
        cost = self.candidates.costs(self.weights, state)
        beams = self.candidates.beams(int(np.argmin(cost)))
        return self.orderer.order(beams, state.ugv_m, state.uav_m)[:limit]


class BeamPlanner:
    """Best beam (n = 1) or n-best beams over every ground cell x every drone-layer voxel.

    n-best picks greedily: after each pick the picked beam's voxels count as crossed once
    more, so the next pick is scored as if the first were already measured.
    """

    def __init__(self, world: World, weights: CostWeights, orderer: Orderer, traversal: str,
                 max_range_m: float, n: int = 1, layer: int | None = None):
        nz, ny, nx = world.shape
        layer = nz - 1 if layer is None else layer
        gy, gx = np.nonzero(world.ugv_free)
        ay, ax = np.nonzero(world.uav_free[layer])
        if gx.size == 0 or ax.size == 0:
            raise ValueError(f"no free ground cell or no free drone voxel in layer {layer}")
        ugv = np.stack([gx, gy, np.zeros_like(gx)], axis=1)
        uav = np.stack([ax, ay, np.full_like(ax, layer)], axis=1)
        ui, ai = np.meshgrid(np.arange(len(ugv)), np.arange(len(uav)), indexing="ij")
        ugv_b, uav_b = ugv[ui.ravel()], uav[ai.ravel()]
        label = "best_beam" if n == 1 else f"n_best_{n}"
        self.candidates = _Candidates(world, ugv_b, uav_b, np.arange(len(ugv_b)), [label] * len(ugv_b),
                                      world.centre_m(ugv_b), traversal, max_range_m)
        if self.candidates.n_groups == 0:
            raise ValueError("no beam from the ground to the drone layer has line of sight")
        self.weights, self.orderer, self.n = weights, orderer, n

    def plan(self, state: PlanState, rng: np.random.Generator, limit: int) -> list[PlannedBeam]:
        c = self.candidates
        cost = c.costs(self.weights, state)
        picks = [int(np.argmin(cost))]
        for _ in range(min(self.n, limit) - 1):
            cols = c.beams(picks[-1])[0].cols
            cost = cost + self.weights.m * (c.incidence_csc[:, cols] @ np.ones(len(cols))) / c.n_crossed
            picks.append(int(np.argmin(cost)))
        beams = [c.beams(p)[0] for p in picks]
        return self.orderer.order(beams, state.ugv_m, state.uav_m)


class RandomPlanner:
    """Thesis reference: rover in a random ground cell, drone in a random free voxel with DLOS."""

    def __init__(self, world: World, traversal: str, max_range_m: float, tries: int = 10_000):
        self.world, self.traversal, self.max_range_m, self.tries = world, traversal, max_range_m, tries
        gy, gx = np.nonzero(world.ugv_free)
        self.ground = np.stack([gx, gy, np.zeros_like(gx)], axis=1)
        az, ay, ax = np.nonzero(world.uav_free)
        self.air = np.stack([ax, ay, az], axis=1)
        if not len(self.ground) or not len(self.air):
            raise ValueError("no free ground cell or no free drone voxel")

    def plan(self, state: PlanState, rng: np.random.Generator, limit: int) -> list[PlannedBeam]:
        for _ in range(self.tries):
            g = self.world.centre_m(self.ground[rng.integers(len(self.ground))])
            a = self.world.centre_m(self.air[rng.integers(len(self.air))])
            rows = beam_rows(self.world, g[None], a[None], self.traversal, self.max_range_m)
            if rows.valid[0]:
                return [PlannedBeam(g, a, "random", rows.rows.indices.copy())]
        raise RuntimeError(f"no random beam with line of sight in {self.tries} tries")
