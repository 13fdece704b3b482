"""The mission core: one brain for the fast simulator and the distributed runtime.

It consumes events (a beam was measured between these actual poses, a task failed) and
emits beam tasks for (rover, drone) pairs. It owns the shared reconstruction and the
planner; it knows nothing of time, transport or the true plume. The fast simulator calls it
directly; the allocator agent calls it from its message loop.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from swarm.beams import beam_rows
from swarm.estimate import Reconstruction
from swarm.plan.strategies import PlannedBeam, PlanState
from swarm.world import World

MAX_CONSECUTIVE_FAILURES = 200


@dataclass(frozen=True)
class BeamTask:
    """Send rover ``ugv_id`` and drone ``uav_id`` to measure one beam (mission frame, m)."""

    task_id: int
    batch_id: int
    ugv_id: str
    uav_id: str
    ugv_goal_m: tuple[float, float, float]
    uav_goal_m: tuple[float, float, float]
    pattern: str


@dataclass(frozen=True)
class Measurement:
    """A TDLAS reading for a task, taken between the vehicles' actual poses (m)."""

    task_id: int
    ugv_m: tuple[float, float, float]
    uav_m: tuple[float, float, float]
    value: float


@dataclass(frozen=True)
class Recorded:
    """What became of a measurement: its beam number (1-based) if it was valid."""

    beam: int
    valid: bool
    n_voxels: int
    length_m: float


@dataclass
class _Pair:
    ugv_id: str
    uav_id: str
    ugv_m: np.ndarray
    uav_m: np.ndarray
    queue: deque = field(default_factory=deque)
    active: BeamTask | None = None


class Mission:
    """Plan, assign and reconstruct until ``beams`` valid beams have been measured.

    Parameters
    ----------
    world : World
    planner : object with ``plan(PlanState, rng, limit) -> list[PlannedBeam]``
    reconstruction : Reconstruction
        The shared estimate; grows with every valid beam.
    beams : int
        Valid beams to measure.
    pairs : list of (ugv_id, uav_id, ugv_start_m, uav_start_m)
    rng : numpy.random.Generator
    traversal : str
        Beam model used for rows built from actual poses.
    max_range_m : float
    use_variance : bool
        Compute the estimate's variance for the planner (cost weight v > 0).
    """

    def __init__(self, world: World, planner, reconstruction: Reconstruction, beams: int,
                 pairs, rng: np.random.Generator, traversal: str, max_range_m: float,
                 use_variance: bool = False):
        self.world, self.planner, self.recon = world, planner, reconstruction
        self.target = beams
        self.rng = rng
        self.traversal, self.max_range_m = traversal, max_range_m
        self.use_variance = use_variance
        self.pairs = {ugv: _Pair(ugv, uav, np.asarray(g, float), np.asarray(a, float))
                      for ugv, uav, g, a in pairs}
        self._pending = np.zeros(world.n_state)
        self._planned: dict[int, PlannedBeam] = {}
        self._next_task = 0
        self._next_batch = 0
        self.failures = 0
        self._consecutive_failures = 0

    @property
    def measured(self) -> int:
        return self.recon.n_beams

    @property
    def estimate(self) -> np.ndarray:
        return self.recon.x

    @property
    def done(self) -> bool:
        return self.measured >= self.target or (
            not self._planned and all(p.active is None and not p.queue for p in self.pairs.values())
            and self._remaining() <= 0)

    def start(self) -> list[BeamTask]:
        """First task for every pair."""
        return [t for p in self.pairs.values() if (t := self._next_for(p)) is not None]

    def on_measurement(self, m: Measurement) -> tuple[Recorded, list[BeamTask]]:
        """Record a reading and return the next task for the pair that took it."""
        pair = self._finish(m.task_id)
        pair.ugv_m, pair.uav_m = np.asarray(m.ugv_m, float), np.asarray(m.uav_m, float)
        rows = beam_rows(self.world, pair.ugv_m[None], pair.uav_m[None], self.traversal,
                         self.max_range_m)
        valid = bool(rows.valid[0])
        if valid:
            self.recon.add(rows.rows, m.value)
            self._consecutive_failures = 0
        else:
            self._failed()
        rec = Recorded(self.measured if valid else 0, valid, int(rows.n_voxels[0]),
                       float(rows.length_m[0]))
        nxt = self._next_for(pair)
        if self.done:
            self.recon.solve()
        return rec, [nxt] if nxt else []

    def on_failed(self, task_id: int, reason: str = "") -> list[BeamTask]:
        """A task could not be carried out (unreachable, timed out, ...)."""
        pair = self._finish(task_id)
        self._failed()
        nxt = self._next_for(pair)
        return [nxt] if nxt else []

    # -- internals -------------------------------------------------------------------
    def _failed(self):
        self.failures += 1
        self._consecutive_failures += 1
        if self._consecutive_failures > MAX_CONSECUTIVE_FAILURES:
            raise RuntimeError(f"{self._consecutive_failures} beams in a row failed; "
                               f"the planner's targets cannot be measured")

    def _finish(self, task_id: int) -> _Pair:
        planned = self._planned.pop(task_id, None)
        if planned is None:
            raise KeyError(f"unknown or finished task {task_id}")
        self._pending[planned.cols] -= 1.0
        for p in self.pairs.values():
            if p.active is not None and p.active.task_id == task_id:
                p.active = None
                return p
        raise KeyError(f"task {task_id} is not active on any pair")

    def _remaining(self) -> int:
        return self.target - self.measured - len(self._planned) - sum(
            len(p.queue) for p in self.pairs.values())

    def _next_for(self, pair: _Pair) -> BeamTask | None:
        if not pair.queue and self._remaining() > 0:
            self._plan(pair)
        if not pair.queue:
            return None
        batch_id, beam = pair.queue.popleft()
        task = BeamTask(self._next_task, batch_id, pair.ugv_id, pair.uav_id,
                        tuple(map(float, beam.ugv_m)), tuple(map(float, beam.uav_m)), beam.pattern)
        self._next_task += 1
        self._planned[task.task_id] = beam
        self._pending[beam.cols] += 1.0
        pair.active = task
        return task

    def _plan(self, pair: _Pair) -> None:
        self.recon.solve()
        variance = self.recon.variance() if self.use_variance else None
        queued = [b for p in self.pairs.values() for _, b in p.queue]
        crossings = self.recon.crossings + self._pending
        for b in queued:
            crossings[b.cols] += 1.0
        state = PlanState(self.recon.x, crossings, pair.ugv_m, pair.uav_m, variance)
        batch = self.planner.plan(state, self.rng, self._remaining())
        pair.queue.extend((self._next_batch, b) for b in batch[:self._remaining()])
        self._next_batch += 1
