"""The books of the mission core: every vehicle's queue and estimates, the tasks, the claims.

This module decides nothing; it keeps what the policies decide from, and keeps it
consistent when a task is queued, finished or handed to another drone:

* each vehicle's FIFO queue of task ids, the task it is on, and where and when it is
  estimated to be after its queue (a drone also: its flight time left, and whether it is
  in the air then);
* the pending tasks with the estimate they were allocated with;
* the beam ends claimed by pending tasks, so that one point stays with one vehicle;
* the beams planned but not yet measured, which count as crossings for the planner;
* running sums over all allocations: airborne time per task, and how long drones waited
  for rovers and rovers for drones (which vehicles are the bottleneck).

Tasks enter the queues in one global order and every vehicle works through its queue in
that order, so the lowest pending task always heads both of its vehicles' queues: no
deadlock, whatever the allocation.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from swarm.mission.events import BeamTask
from swarm.plan.strategies import PlannedBeam

_SAME_POINT_M = 0.5


def point_key(goal_m, kind: int) -> tuple:
    """Key of a beam end (kind 0 rover, 1 drone), to _SAME_POINT_M."""
    return (kind,) + tuple(int(round(float(c) / _SAME_POINT_M)) for c in goal_m)


@dataclass
class VehiclePlan:
    """One vehicle as the mission core plans it (mission frame, m; mission clock, s)."""

    id: str
    ground: bool
    pos_m: np.ndarray
    """Where it was last reported."""
    queue: deque = field(default_factory=deque)
    active: int | None = None
    """Task dispatched to it and not yet finished."""
    plan_pos_m: np.ndarray = None
    """Where it will be after its queue."""
    plan_free_s: float = 0.0
    """When it is estimated to finish its queue (mission clock)."""
    plan_battery_s: float = np.inf
    """Drones: estimated flight time left after its queue, s."""
    plan_airborne: bool = False
    """Drones: whether it is estimated to be in the air after its queue (it starts landed)."""
    swap: int | None = None
    """Drones: the battery swap it is carrying out (it takes no task until it is done)."""

    def __post_init__(self):
        self.plan_pos_m = self.pos_m.copy()
        self.home_m = self.pos_m.copy()

    @property
    def idle(self) -> bool:
        """Nothing dispatched and nothing queued."""
        return self.active is None and not self.queue


@dataclass(frozen=True)
class Estimate:
    """When a rover and a drone would complete a beam, and what it costs the drone (s)."""

    done_s: float
    ugv_s: float
    """The rover's arrival."""
    uav_s: float
    """The drone's arrival."""
    uav_battery_s: float
    """The drone's flight time left after the beam."""
    swap: bool
    """The drone swaps its battery before the beam."""
    air_s: float = 0.0
    """The drone's estimated airborne time for the task (from its queue's end or its swap)."""


@dataclass
class PlannedTask:
    """A pending task: what it is, the beam it measures, and how it was estimated."""

    task: BeamTask
    beam: PlannedBeam
    est: Estimate
    """The estimate it was allocated with (or taken over with)."""
    swap: bool = False
    """A swap is still to come before it: planned (``est.swap``) and not yet ordered."""


class Fleet:
    """Vehicles, pending tasks and claims of one mission.

    Parameters
    ----------
    ugvs, uavs : dict of id -> (3,) start position, metres
    full_battery_s : float
        A drone's flight time at the start, s (inf: no budget).
    n_state : int
        State voxels, for the crossings of beams planned and not yet measured.
    task_base : int
        First task id.
    """

    def __init__(self, ugvs: dict, uavs: dict, full_battery_s: float, n_state: int, task_base: int = 0):
        self.vehicles: dict[str, VehiclePlan] = {}
        for vid, p in ugvs.items():
            self.vehicles[vid] = VehiclePlan(vid, True, np.asarray(p, float))
        for vid, p in uavs.items():
            self.vehicles[vid] = VehiclePlan(vid, False, np.asarray(p, float), plan_battery_s=full_battery_s)
        self.ugv_ids, self.uav_ids = list(ugvs), list(uavs)
        self.tasks: dict[int, PlannedTask] = {}
        self.claims: dict[tuple, tuple[str, int]] = {}
        """Beam ends claimed by pending tasks: point -> (vehicle id, number of tasks there)."""
        self.pending = np.zeros(n_state)
        """Crossings of the beams planned and not yet measured, per state voxel."""
        self.next_task = task_base
        self.next_batch = 0
        self.now_s = 0.0
        """The mission clock: the latest time an event carried."""
        self.lost: set[str] = set()
        """Vehicles out of the mission (link or agent lost) until they are back."""
        self.air_s, self.air_n = 0.0, 0
        """Estimated airborne time of all tasks so far, s, and their number."""
        self.drone_waits_s = self.rover_waits_s = 0.0
        """Estimated time drones waited for rovers, and rovers for drones, over all tasks, s."""

    def new_task_id(self) -> int:
        task_id = self.next_task
        self.next_task += 1
        return task_id

    def owner(self, goal_m, kind: int) -> str | None:
        """The vehicle whose pending task claims this beam end (kind 0 rover, 1 drone)."""
        claim = self.claims.get(point_key(goal_m, kind))
        return None if claim is None else claim[0]

    def later(self, v: VehiclePlan) -> list[PlannedTask]:
        """The tasks a vehicle is on or has queued, in order."""
        return [self.tasks[i] for i in ([v.active] if v.active is not None else []) + list(v.queue)]

    def queue(self, beam: PlannedBeam, ugv_id: str, uav_id: str, est: Estimate) -> BeamTask:
        """Queue ``beam`` for a rover and a drone, as estimated."""
        task = BeamTask(self.new_task_id(), self.next_batch, ugv_id, uav_id,
                        tuple(map(float, beam.ugv_m)), tuple(map(float, beam.uav_m)), beam.pattern)
        self.tasks[task.task_id] = PlannedTask(task, beam, est, est.swap)
        self.pending[beam.cols] += 1.0
        for point, vid in ((point_key(beam.ugv_m, 0), ugv_id), (point_key(beam.uav_m, 1), uav_id)):
            owner, n = self.claims.get(point, (vid, 0))
            self.claims[point] = (owner, n + 1)
        for vid, goal in ((ugv_id, beam.ugv_m), (uav_id, beam.uav_m)):
            v = self.vehicles[vid]
            v.queue.append(task.task_id)
            v.plan_free_s = est.done_s
            v.plan_pos_m = np.asarray(goal, float)
        drone = self.vehicles[uav_id]
        self.air_s += est.air_s
        self.air_n += 1
        self.drone_waits_s += max(0.0, est.ugv_s - est.uav_s)
        self.rover_waits_s += max(0.0, est.uav_s - est.ugv_s)
        drone.plan_battery_s, drone.plan_airborne = est.uav_battery_s, True
        return task

    def finish(self, task_id: int) -> PlannedTask:
        """Take a task out of the books (measured, failed or void); returns it."""
        t = self.tasks.pop(task_id, None)
        if t is None:
            raise KeyError(f"unknown or finished task {task_id}")
        self.pending[t.beam.cols] -= 1.0
        for point in (point_key(t.task.ugv_goal_m, 0), point_key(t.task.uav_goal_m, 1)):
            vid, n = self.claims[point]
            if n == 1:
                del self.claims[point]
            else:
                self.claims[point] = (vid, n - 1)
        for vid in (t.task.ugv_id, t.task.uav_id):
            v = self.vehicles[vid]
            if v.active == task_id:
                v.active = None
            elif task_id in v.queue:
                v.queue.remove(task_id)
            if v.idle and v.swap is None:
                v.plan_free_s = self.now_s
                v.plan_pos_m = v.pos_m.copy()
        return t

    def hand_over(self, t: PlannedTask, busy: VehiclePlan, to: VehiclePlan, est: Estimate) -> BeamTask:
        """Give task ``t``, queued for drone ``busy``, to the idle drone ``to`` at once."""
        busy.queue.remove(t.task.task_id)
        t.task = replace(t.task, uav_id=to.id)
        t.est = est
        self.claims[point_key(t.task.uav_goal_m, 1)] = (to.id, 1)
        to.active = t.task.task_id
        to.plan_free_s, to.plan_pos_m = est.done_s, np.asarray(t.task.uav_goal_m, float)
        to.plan_battery_s, to.plan_airborne = est.uav_battery_s, True
        return t.task
