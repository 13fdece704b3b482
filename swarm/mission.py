"""The mission core: one brain for the fast simulator and the distributed runtime.

It consumes events (a beam was measured between these actual poses, a task failed) and
emits dispatches: "vehicle V, carry out your part of task T now". It owns the shared
reconstruction, the planner(s) and the allocation of beams to vehicles; it knows nothing
of transport or of the true plume, and of time only the mission clock that events carry.

Allocation (``mode``):

* ``pairs``: fixed (rover, drone) pairs over the whole area; each beam goes to the pair
  that is estimated to finish it first.
* ``sections``: the area is split into one section per pair; each pair plans and measures
  only in its own section.
* ``free``: any rover with any drone; each beam goes to the rover and the drone that can
  complete it earliest, given where they are and what they already have to do.

Every vehicle works through its own FIFO queue; tasks enter the queues in one global order,
so the lowest pending task is at the head of both its vehicles' queues and the swarm never
deadlocks. Estimates use the thesis time model (:class:`swarm.plan.strategies.Travel`) and,
for drones, a flight-time budget (:class:`BatteryBudget`): a task that the drone's battery
would not afford is estimated after a trip home and a swap, as the drone will really fly
it. Idle drones low on battery are sent for a swap (:class:`SwapTask`), in a free swarm one
at a time, so that the other drones cover for them.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from swarm.beams import beam_rows
from swarm.estimate import Reconstruction
from swarm.plan.strategies import PlannedBeam, PlanState, Travel
from swarm.world import World

MAX_CONSECUTIVE_FAILURES = 200
MODES = ("pairs", "sections", "free")
_SAME_POINT_M = 0.5
_REPLANS = 3


def _point(goal_m, kind: int) -> tuple:
    """Key of a beam end (kind 0 rover, 1 drone), to _SAME_POINT_M."""
    return (kind,) + tuple(int(round(float(c) / _SAME_POINT_M)) for c in goal_m)


@dataclass(frozen=True)
class BeamTask:
    """Rover ``ugv_id`` and drone ``uav_id`` measure one beam (mission frame, m)."""

    task_id: int
    batch_id: int
    ugv_id: str
    uav_id: str
    ugv_goal_m: tuple[float, float, float]
    uav_goal_m: tuple[float, float, float]
    pattern: str


@dataclass(frozen=True)
class SwapTask:
    """Drone ``uav_id`` flies home, lands and has its battery swapped; it stays landed
    until its next task (mission frame, m)."""

    task_id: int
    uav_id: str
    home_m: tuple[float, float, float]


@dataclass(frozen=True)
class Dispatch:
    """Vehicle ``vehicle_id`` should now go to its end of ``task`` (or swap its battery)."""

    vehicle_id: str
    task: BeamTask | SwapTask

    @property
    def is_swap(self) -> bool:
        return isinstance(self.task, SwapTask)

    @property
    def is_ugv(self) -> bool:
        return not self.is_swap and self.vehicle_id == self.task.ugv_id

    @property
    def goal_m(self) -> tuple[float, float, float]:
        if self.is_swap:
            return self.task.home_m
        return self.task.ugv_goal_m if self.is_ugv else self.task.uav_goal_m


@dataclass(frozen=True)
class Measurement:
    """A TDLAS reading for a task, taken between the vehicles' actual poses (m) at
    mission time ``time_s``."""

    task_id: int
    ugv_m: tuple[float, float, float]
    uav_m: tuple[float, float, float]
    value: float
    time_s: float
    uav_battery_s: float | None = None
    """The drone's remaining flight time at the reading, s (None: not known)."""


@dataclass(frozen=True)
class BatteryBudget:
    """A drone's flight-time budget as the allocator plans with it (THESIS.md §7: 18 min).

    A task is planned after a swap when it would leave less than ``reserve_s`` for the way
    home; the mission core then orders that swap before the task. The drones keep the same
    rule as a safety net. ``lift_s`` is one take-off or landing at home; ``margin_s`` what
    the thesis-model estimates leave out of the legs there and home (acceleration, yaw),
    so that the core's swaps come before the drones' own. All in seconds.
    """

    flight_time_s: float
    reserve_s: float
    swap_s: float
    lift_s: float
    margin_s: float = 0.0


@dataclass(frozen=True)
class Recorded:
    """What became of a measurement: its beam number (1-based) if it was valid."""

    beam: int
    valid: bool
    n_voxels: int
    length_m: float


@dataclass
class _Vehicle:
    id: str
    ground: bool
    pos_m: np.ndarray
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


@dataclass
class _Task:
    task: BeamTask
    beam: PlannedBeam
    est: "_Estimate"
    """The estimate it was allocated with (or taken over with)."""
    swap: bool = False
    """A swap is still to come before it: planned (``est.swap``) and not yet ordered."""


@dataclass(frozen=True)
class _Estimate:
    done_s: float
    ugv_s: float
    uav_s: float
    uav_battery_s: float
    swap: bool
    air_s: float = 0.0
    """The drone's estimated airborne time for the task (from its queue's end or its swap)."""


class Mission:
    """Plan, allocate and reconstruct until ``beams`` valid beams have been measured.

    Parameters
    ----------
    world : World
    planners : dict
        ``{ugv_id: planner}`` in ``sections`` mode, else ``{None: planner}``; a planner has
        ``plan(PlanState, rng, limit) -> list[PlannedBeam]``.
    reconstruction : Reconstruction
        The shared estimate; grows with every valid beam.
    beams : int
        Valid beams to measure.
    ugvs, uavs : dict of id -> (3,) start position, metres
    mode : {"pairs", "sections", "free"}
    pairs : list of (ugv_id, uav_id)
        Fixed pairs (``pairs`` and ``sections`` modes).
    travel : Travel
        Travel-time estimates for allocation.
    dwell_s : float
        Time per reading, for the estimates.
    rng : numpy.random.Generator
    traversal : str
        Beam model used for rows built from actual poses.
    max_range_m : float
    use_variance : bool
        Compute the estimate's variance for the planner (cost weight v > 0).
    battery : BatteryBudget or None
        Drones' flight-time budget for the estimates; None for unlimited.
    task_base : int
        First task id. A restarted allocator starts above every id its predecessor used, so
        that late messages about old tasks cannot be mistaken for new ones.
    """

    def __init__(self, world: World, planners: dict, reconstruction: Reconstruction, beams: int,
                 ugvs: dict, uavs: dict, mode: str, pairs: list[tuple[str, str]], travel: Travel,
                 dwell_s: float, rng: np.random.Generator, traversal: str, max_range_m: float,
                 use_variance: bool = False, battery: BatteryBudget | None = None,
                 task_base: int = 0):
        if mode not in MODES:
            raise ValueError(f"mode {mode!r}, expected one of {MODES}")
        self.world, self.planners, self.recon = world, planners, reconstruction
        self.target, self.mode, self.travel, self.dwell_s = beams, mode, travel, dwell_s
        self.rng, self.traversal, self.max_range_m = rng, traversal, max_range_m
        self.use_variance, self.battery = use_variance, battery
        self.vehicles: dict[str, _Vehicle] = {}
        for vid, p in ugvs.items():
            self.vehicles[vid] = _Vehicle(vid, True, np.asarray(p, float))
        full_s = np.inf if battery is None else battery.flight_time_s
        for vid, p in uavs.items():
            self.vehicles[vid] = _Vehicle(vid, False, np.asarray(p, float), plan_battery_s=full_s)
        self.ugv_ids, self.uav_ids = list(ugvs), list(uavs)
        self.pair_of = dict(pairs)
        self._tasks: dict[int, _Task] = {}
        # beam ends claimed by pending tasks: point -> (vehicle id, number of tasks there)
        self._claims: dict[tuple, tuple[str, int]] = {}
        self._pending = np.zeros(world.n_state)
        self._next_task = task_base
        self._next_batch = 0
        self.now_s = 0.0
        self.failures = 0
        self._consecutive_failures = 0
        self._air_s, self._air_n = 0.0, 0
        """Estimated airborne time of all tasks so far, s, and their number."""
        self._drone_waits_s = self._rover_waits_s = 0.0
        """Estimated time drones waited for rovers, and rovers for drones, over all tasks, s."""
        self.lost: set[str] = set()
        """Vehicles out of the mission (link or agent lost) until they are back."""
        self.reassigned = 0

    # -- public -----------------------------------------------------------------------
    @property
    def measured(self) -> int:
        return self.recon.n_beams

    @property
    def estimate(self) -> np.ndarray:
        return self.recon.x

    @property
    def done(self) -> bool:
        return self.measured >= self.target or (not self._tasks and self._remaining() <= 0)

    def start(self) -> list[Dispatch]:
        """Plan the first batches and dispatch the first task of every vehicle."""
        self._refill()
        return self._dispatch_idle()

    def on_measurement(self, m: Measurement) -> tuple[Recorded, list[Dispatch]]:
        """Record a reading; return what the freed vehicles (and any idle ones) do next."""
        self.now_s = max(self.now_s, m.time_s)
        t = self._tasks.get(m.task_id)
        if t is None:
            raise KeyError(f"unknown or finished task {m.task_id}")
        ugv, uav = self.vehicles[t.task.ugv_id], self.vehicles[t.task.uav_id]
        ugv.pos_m, uav.pos_m = np.asarray(m.ugv_m, float), np.asarray(m.uav_m, float)
        self._finish(m.task_id)
        if m.uav_battery_s is not None and self.battery is not None:
            self._sync_battery(uav, t, float(m.uav_battery_s))
        rec = self._record(m)
        if not rec.valid:
            self._count_failure()
        if self.done:
            self.recon.solve()
            return rec, []
        self._refill()
        return rec, self._dispatch_idle()

    def on_failed(self, task_id: int, time_s: float, reason: str = "") -> list[Dispatch]:
        """A task could not be carried out (unreachable, timed out, no line of sight)."""
        self.now_s = max(self.now_s, time_s)
        self._finish(task_id)
        self._count_failure()
        self._refill()
        return self._dispatch_idle()

    def on_swapped(self, task_id: int, time_s: float, battery_s: float | None = None) -> list[Dispatch]:
        """Drone swap ``task_id`` is done: the drone stands on its pad with ``battery_s``
        (s, None: full)."""
        self.now_s = max(self.now_s, time_s)
        v = next((v for v in self.vehicles.values() if v.swap == task_id), None)
        if v is None:
            raise KeyError(f"unknown or finished swap {task_id}")
        v.swap = None
        v.pos_m = v.home_m.copy()
        if v.active is None and not v.queue:
            self._plan_on_pad(v, self.now_s, battery_s)
        self._refill()
        return self._dispatch_idle()

    def vehicle_lost(self, vehicle_id: str, time_s: float) -> tuple[list[int], list[Dispatch]]:
        """A vehicle dropped out (autopilot link or agent lost): its tasks go to the others.

        Returns the ids of the tasks taken from it (void from now on; their beams are
        re-assigned as new tasks where another rover-drone combination can take them), and
        of its battery swap if one was under way, and what the vehicles do next."""
        self.now_s = max(self.now_s, time_s)
        v = self.vehicles[vehicle_id]
        if vehicle_id in self.lost:
            return [], []
        self.lost.add(vehicle_id)
        swap = [v.swap] if v.swap is not None else []
        v.swap = None
        void = ([v.active] if v.active is not None else []) + list(v.queue)
        beams = [self._finish(task_id) for task_id in void]
        for t in beams:
            if self._assign(t.beam, t.task.ugv_id):
                self.reassigned += 1
        self._refill()
        return swap + void, self._dispatch_idle()

    def vehicle_back(self, vehicle_id: str, pos_m, time_s: float) -> list[Dispatch]:
        """A lost vehicle is available again at ``pos_m`` (m)."""
        self.now_s = max(self.now_s, time_s)
        if vehicle_id not in self.lost:
            return []
        self.lost.discard(vehicle_id)
        v = self.vehicles[vehicle_id]
        v.pos_m = np.asarray(pos_m, float)
        v.plan_pos_m, v.plan_free_s = v.pos_m.copy(), self.now_s
        self._refill()
        return self._dispatch_idle()

    @property
    def stalled(self) -> bool:
        """Beams remain but no rover-drone combination is available to measure them."""
        return not self.done and not self._tasks and not self._combos()

    def place(self, vehicle_id: str, pos_m, battery_s: float | None = None) -> None:
        """Where a vehicle is before :meth:`start` (a restarted allocator: as its state
        reports it), m; for a drone also its flight time left, s (None: unknown, taken as
        full). A drone below half its hover height is taken to be on its pad."""
        v = self.vehicles[vehicle_id]
        if v.active is not None or v.queue or v.swap is not None:
            raise ValueError(f"place {vehicle_id}: only before start, while it has no task")
        v.pos_m = np.asarray(pos_m, float)
        v.plan_pos_m = v.pos_m.copy()
        if not v.ground:
            v.plan_airborne = bool(v.pos_m[2] > v.home_m[2] / 2)
            if battery_s is not None and self.battery is not None:
                v.plan_battery_s = float(battery_s)

    def skip_task_ids(self, below: int) -> None:
        """Number new tasks from the next multiple of 10**6 at or above ``below`` (a restarted
        allocator, above its predecessor's tasks)."""
        if below > self._next_task:
            self._next_task = -(-below // 10**6) * 10**6

    def record(self, m: Measurement) -> Recorded:
        """Add a reading that no current task asked for (a log replayed after an allocator
        restart, or a task of the previous allocator): no measurement is thrown away."""
        self.now_s = max(self.now_s, m.time_s)
        return self._record(m)

    def _record(self, m: Measurement) -> Recorded:
        rows = beam_rows(self.world, np.asarray(m.ugv_m, float)[None], np.asarray(m.uav_m, float)[None],
                         self.traversal, self.max_range_m)
        valid = bool(rows.valid[0])
        if valid:
            self.recon.add(rows.rows, m.value)
            self._consecutive_failures = 0
        return Recorded(self.measured if valid else 0, valid, int(rows.n_voxels[0]),
                        float(rows.length_m[0]))

    def task(self, task_id: int) -> BeamTask:
        return self._tasks[task_id].task

    # -- internals --------------------------------------------------------------------
    def _count_failure(self):
        self.failures += 1
        self._consecutive_failures += 1
        if self._consecutive_failures > MAX_CONSECUTIVE_FAILURES:
            raise RuntimeError(f"{self._consecutive_failures} beams in a row failed; "
                               f"the planner's targets cannot be measured")

    def _finish(self, task_id: int) -> _Task:
        t = self._tasks.pop(task_id, None)
        if t is None:
            raise KeyError(f"unknown or finished task {task_id}")
        self._pending[t.beam.cols] -= 1.0
        for point in (_point(t.task.ugv_goal_m, 0), _point(t.task.uav_goal_m, 1)):
            vid, n = self._claims[point]
            if n == 1:
                del self._claims[point]
            else:
                self._claims[point] = (vid, n - 1)
        for vid in (t.task.ugv_id, t.task.uav_id):
            v = self.vehicles[vid]
            if v.active == task_id:
                v.active = None
            elif task_id in v.queue:
                v.queue.remove(task_id)
            if not v.queue and v.active is None and v.swap is None:
                v.plan_free_s = self.now_s
                v.plan_pos_m = v.pos_m.copy()
        return t

    def _sync_battery(self, uav: _Vehicle, done: _Task, battery_s: float) -> None:
        """Re-estimate the drone's battery after its queue from what its reading reported,
        less the estimated airborne time of the tasks still queued; a swap estimated in its
        queue makes the rest independent of the battery now, unless the drone has swapped
        on its own meanwhile (more than half a battery above the estimate): then the swaps
        planned in its queue are dropped."""
        later = [self._tasks[i] for i in ([uav.active] if uav.active is not None else []) + list(uav.queue)]
        b = self.battery
        if battery_s - done.est.uav_battery_s > (b.flight_time_s - b.reserve_s) / 2:
            for t in later:
                t.swap = False
        if uav.swap is None and not any(t.swap for t in later):
            uav.plan_battery_s = battery_s - sum(t.est.air_s for t in later)
            uav.plan_airborne = True

    def _remaining(self) -> int:
        return self.target - self.measured - len(self._tasks)

    def _dispatch_idle(self) -> list[Dispatch]:
        out = []
        for v in self.vehicles.values():
            if v.active is not None or v.swap is not None or v.id in self.lost:
                continue
            if not v.ground and v.queue and self._tasks[v.queue[0]].swap:
                self._tasks[v.queue[0]].swap = False  # planned after a swap: swap first
                out.append(self._start_swap(v, planned=True))
            elif v.queue:
                v.active = v.queue.popleft()
                out.append(Dispatch(v.id, self._tasks[v.active].task))
            elif not v.ground and self._swap_now(v):
                out.append(self._start_swap(v))
            elif not v.ground and self.mode == "free" and (taken := self._take_over(v)) is not None:
                out.append(taken)
        return out

    def _take_over(self, a: _Vehicle) -> Dispatch | None:
        """An idle drone takes over the task a rover is on while that task's drone is still
        busy with another, when the delay to that task is less than the flight time it
        saves the busy drone (free swarm).

        Only when drones are clearly the bottleneck (rovers have waited more than twice as
        long for drones as drones for rovers, in the estimates so far): the greedy
        allocation gives each beam to the drone that finishes it first, which can keep a
        near, busy drone busier while another stands idle. Otherwise rovers are the
        bottleneck and a delay to their task costs more than the drone time saved."""
        if 2 * self._drone_waits_s > self._rover_waits_s:
            return None
        best, best_gain = None, 0.0
        for g_id in self.ugv_ids:
            tid = self.vehicles[g_id].active
            if tid is None:
                continue
            t = self._tasks[tid]
            b = self.vehicles[t.task.uav_id]
            if b is a or b.active == tid or not b.queue or b.queue[0] != tid or t.swap \
                    or self._claims[_point(t.task.uav_goal_m, 1)][1] > 1:
                continue
            cur = self._tasks[b.active] if b.active is not None else None
            b_from = cur.task.uav_goal_m if cur is not None else b.pos_m
            b_start = max(self.now_s, cur.est.done_s if cur is not None else self.now_s)
            b_leg = self.travel.uav_s(b_from, t.task.uav_goal_m)
            old = max(t.est.ugv_s, b_start + b_leg) + self.dwell_s
            est = self._estimate(self.vehicles[g_id], a, t.beam)
            if est.swap:
                continue
            new = max(t.est.ugv_s, est.uav_s) + self.dwell_s
            gain = (b_leg + self.dwell_s) - max(0.0, new - old)
            if gain > best_gain:
                best, best_gain = (t, b, est, new), gain
        if best is None:
            return None
        t, b, est, new = best
        tid = t.task.task_id
        b.queue.remove(tid)
        t.task = replace(t.task, uav_id=a.id)
        t.est = replace(est, done_s=new)
        self._claims[_point(t.task.uav_goal_m, 1)] = (a.id, 1)
        a.active = tid
        a.plan_free_s, a.plan_pos_m = new, np.asarray(t.task.uav_goal_m, float)
        a.plan_battery_s, a.plan_airborne = est.uav_battery_s, True
        return Dispatch(a.id, t.task)

    def _left_s(self, v: _Vehicle) -> float:
        """A drone's estimated flight time left now, s (it hovers while it waits)."""
        idle_s = max(0.0, self.now_s - v.plan_free_s) if v.plan_airborne else 0.0
        return v.plan_battery_s - idle_s

    def _swap_now(self, v: _Vehicle) -> bool:
        """Whether an idle drone should go for a battery swap now.

        Always when it probably cannot afford its next task (the mission's average airborne
        time per task from here, then the way home). In a free swarm also when no drone is
        swapping, it is the one that must swap soonest, another must swap before this
        one's swap would be over, and drones have time to spare (in the estimates so far
        they waited longer for rovers than rovers for them): swaps then come one at a time
        and the other drones cover for the one swapping. Drones that all start full would
        otherwise all swap at once, and every rover would wait.
        """
        b = self.battery
        if b is None or not v.plan_airborne or not self._air_n:
            return False
        slack = self._swap_slack_s(v)
        if slack < 0:
            return True
        if self.mode != "free":
            return False  # a fixed pair's rover waits for its drone's swap whenever it comes
        if self._drone_waits_s <= self._rover_waits_s:
            return False  # drones are the bottleneck: an early swap costs more than it saves
        drones = [self.vehicles[a] for a in self.uav_ids if a not in self.lost and a != v.id]
        if any(o.swap is not None for o in drones):
            return False
        swap_s = 2 * (self.travel.uav_s(v.home_m, v.pos_m) + b.lift_s) + b.swap_s  # there and back
        # when each other drone will have to swap, from now
        others = [self._swap_slack_s(o) + max(0.0, o.plan_free_s - self.now_s) for o in drones if o.plan_airborne]
        if any(r < slack for r in others):
            return False  # another drone's turn comes first
        return any(r < slack + swap_s for r in others)

    def _swap_slack_s(self, v: _Vehicle) -> float:
        """Flight time a drone has after its queue beyond an average task, the way home and
        the reserve, s (negative: it should swap before its next task)."""
        b = self.battery
        home_s = self.travel.uav_s(v.home_m, v.plan_pos_m)
        return self._left_s(v) - self._air_s / self._air_n - home_s - b.lift_s - b.margin_s - b.reserve_s

    def _start_swap(self, v: _Vehicle, planned: bool = False) -> Dispatch:
        """Send a drone home for a swap: one its next task was planned after (``planned``:
        the queue's estimates include it), or an idle one, now rather than when its next
        task comes."""
        b = self.battery
        task = SwapTask(self._next_task, v.id, tuple(map(float, v.home_m)))
        self._next_task += 1
        v.swap = task.task_id
        if not planned:
            self._plan_on_pad(v, self.now_s + self.travel.uav_s(v.home_m, v.pos_m) + b.lift_s + b.swap_s)
        return Dispatch(v.id, task)

    def _plan_on_pad(self, v: _Vehicle, free_s: float, battery_s: float | None = None) -> None:
        """Plan drone ``v`` as standing on its pad from ``free_s`` (mission clock) with
        ``battery_s`` of flight time (s; None: a full battery)."""
        v.plan_pos_m, v.plan_free_s, v.plan_airborne = v.home_m.copy(), free_s, False
        v.plan_battery_s = self.battery.flight_time_s if battery_s is None else float(battery_s)

    def _refill(self) -> None:
        """Plan for every rover with nothing left to do.

        A batch planned from an idle rover's position may go to vehicles that finish it
        sooner; the idle rover then plans again, up to ``_REPLANS`` times, so that it does
        not stand idle while beams remain."""
        for ugv_id in self.ugv_ids:
            v = self.vehicles[ugv_id]
            partners = [a for g, a in self._combos() if g == ugv_id]
            for _ in range(_REPLANS):
                if not partners or v.queue or v.active is not None or self._remaining() <= 0:
                    break
                planner = self.planners.get(ugv_id if self.mode == "sections" else None)
                uav = min((self.vehicles[u] for u in partners), key=lambda a: a.plan_free_s)
                batch = self._plan(planner, v.plan_pos_m, uav.plan_pos_m)
                for beam in batch[:self._remaining()]:
                    self._assign(beam, ugv_id)
                self._next_batch += 1

    def _plan(self, planner, ugv_m, uav_m) -> list[PlannedBeam]:
        self.recon.solve()
        variance = self.recon.variance() if self.use_variance else None
        pending = tuple(t.beam for t in self._tasks.values())
        state = PlanState(self.recon.x, self.recon.crossings + self._pending, ugv_m, uav_m, variance,
                          self.recon, pending)
        return planner.plan(state, self.rng, self._remaining())

    def _combos(self) -> list[tuple[str, str]]:
        """(rover, drone) combinations that may measure, lost vehicles left out."""
        if self.mode == "free":
            combos = [(g, a) for g in self.ugv_ids for a in self.uav_ids]
        else:
            combos = list(self.pair_of.items())
        return [(g, a) for g, a in combos if g not in self.lost and a not in self.lost]

    def _candidates(self, beam: PlannedBeam, planning_ugv: str) -> list[tuple[str, str]]:
        combos = self._combos()
        if self.mode == "sections":
            return [c for c in combos if c[0] == planning_ugv]
        # a point already claimed by one vehicle stays with it (no two drones at one point)
        for goal, idx in ((beam.uav_m, 1), (beam.ugv_m, 0)):
            owner = self._claims.get(_point(goal, idx))
            if owner is not None:
                combos = [c for c in combos if c[idx] == owner[0]] or combos
        return combos

    def _estimate(self, g: _Vehicle, a: _Vehicle, beam: PlannedBeam) -> _Estimate:
        """When rover ``g`` and drone ``a`` would complete ``beam`` after their queues."""
        t_g = max(g.plan_free_s, self.now_s) + self.travel.ugv_s(g.plan_pos_m, beam.ugv_m)
        start = max(a.plan_free_s, self.now_s)
        b = self.battery
        if b is None:
            t_a = start + self.travel.uav_s(a.plan_pos_m, beam.uav_m)
            return _Estimate(max(t_g, t_a) + self.dwell_s, t_g, t_a, np.inf, False)
        home_s = self.travel.uav_s(a.home_m, beam.uav_m)
        if a.plan_airborne:
            battery = a.plan_battery_s - (start - a.plan_free_s)  # hovering until then
            t_a = start + self.travel.uav_s(a.plan_pos_m, beam.uav_m)
        else:
            battery, t_a = a.plan_battery_s, start + b.lift_s + home_s
        done = max(t_g, t_a) + self.dwell_s
        left = battery - (done - start)
        if not a.plan_airborne or left - home_s - b.lift_s - b.margin_s >= b.reserve_s:
            return _Estimate(done, t_g, t_a, left, False, a.plan_battery_s - left)
        landed = start + self.travel.uav_s(a.plan_pos_m, a.home_m) + b.lift_s + b.swap_s
        t_a = landed + b.lift_s + home_s
        done = max(t_g, t_a) + self.dwell_s
        return _Estimate(done, t_g, t_a, b.flight_time_s - (done - landed), True, done - landed)

    def _assign(self, beam: PlannedBeam, planning_ugv: str) -> bool:
        """Queue ``beam`` for the combination that completes it first; False if none may."""
        best, best_key = None, (np.inf, np.inf)
        for g_id, a_id in self._candidates(beam, planning_ugv):
            est = self._estimate(self.vehicles[g_id], self.vehicles[a_id], beam)
            # earliest completion first; among equals, the vehicles that get there soonest
            key = (round(est.done_s, 6), est.ugv_s + est.uav_s)
            if key < best_key:
                best, best_key, best_est = (g_id, a_id), key, est
        if best is None:
            return False
        g_id, a_id = best
        task = BeamTask(self._next_task, self._next_batch, g_id, a_id,
                        tuple(map(float, beam.ugv_m)), tuple(map(float, beam.uav_m)), beam.pattern)
        self._next_task += 1
        self._tasks[task.task_id] = _Task(task, beam, best_est, best_est.swap)
        self._pending[beam.cols] += 1.0
        for point, vid in ((_point(beam.ugv_m, 0), g_id), (_point(beam.uav_m, 1), a_id)):
            owner, n = self._claims.get(point, (vid, 0))
            self._claims[point] = (owner, n + 1)
        for vid, goal in ((g_id, beam.ugv_m), (a_id, beam.uav_m)):
            v = self.vehicles[vid]
            v.queue.append(task.task_id)
            v.plan_free_s = best_est.done_s
            v.plan_pos_m = np.asarray(goal, float)
        drone = self.vehicles[a_id]
        self._air_s += best_est.air_s
        self._air_n += 1
        self._drone_waits_s += max(0.0, best_est.ugv_s - best_est.uav_s)
        self._rover_waits_s += max(0.0, best_est.uav_s - best_est.ugv_s)
        drone.plan_battery_s, drone.plan_airborne = best_est.uav_battery_s, True
        return True
