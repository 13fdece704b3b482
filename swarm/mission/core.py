"""The event core: events in, dispatches out; the shared estimate and re-planning.

:class:`Mission` is the one brain that the fast simulator and the allocator agent both
drive. It decides when to plan (a rover with nothing left to do gets a batch planned from
where it will be) and what each idle vehicle does next (the head of its queue, a swap, a
take-over); it adds every valid reading to the shared reconstruction. Who measures a beam
is the allocation's decision (:mod:`swarm.mission.allocation`), when a drone swaps the
battery policy's (:mod:`swarm.mission.battery`); the books are in :mod:`swarm.mission.fleet`.

It knows nothing about transport or the true plume, and of time only what events carry,
so the fast simulator and the runtime feed it the same events and get the same decisions.
"""

from __future__ import annotations

import numpy as np

from swarm.ambient import make_background
from swarm.beams import beam_rows
from swarm.mission.allocation import ALLOCATIONS
from swarm.mission.battery import battery_policy
from swarm.mission.events import BeamTask, Dispatch, Reading, Recorded
from swarm.mission.fleet import Fleet
from swarm.plan.strategies import PlannedBeam, PlanState

MAX_CONSECUTIVE_FAILURES = 200
_REPLANS = 3
REFRESH_GROWTH = 0.05
"""For planners that do not read the estimate at every decision (``reads_estimate``
False): the estimate is refreshed when the beams since the last refresh reach this
fraction of all beams (and at least ``REFRESH_BEAMS``), so that a mission of n beams costs
O(log n) solves, not O(n), and the reported error lags by at most 5 % of the beams (with
sweeps' four readings a second, 10 s of mission time at 800 beams). At 2 % and 4 beams,
solves took a third of a sweeping mission's CPU time."""
REFRESH_BEAMS = 16


class Mission:
    """Plan, allocate and reconstruct until ``cfg.beams`` valid beams have been measured.

    Parameters
    ----------
    setup : swarm.build.Setup
        The world, the vehicles' starts and pairs, the planners, travel times, the drones'
        battery budget, and the config (beams, ``swarm.mode``, dwell, beam model, range,
        whether the planner wants the estimate's variance).
    reconstruction : Reconstruction
        The shared estimate (``add/solve/x/crossings/n_beams/iterations/variance``); grows
        with every valid beam.
    rng : numpy.random.Generator
        The planner's.
    task_base : int
        First task id.
    """

    def __init__(self, setup, reconstruction, rng: np.random.Generator, task_base: int = 0):
        cfg = setup.cfg
        self.world, self.recon, self.rng = setup.world, reconstruction, rng
        self.target = cfg.beams
        self.traversal, self.max_range_m = cfg.reconstruction.traversal, cfg.sensor.beam_range_m
        self.background = make_background(cfg.sensor)
        """Removes the ambient background from each reading (swarm.ambient)."""
        self.use_variance = cfg.cost.v > 0
        full_s = np.inf if setup.battery is None else setup.battery.flight_time_s
        self.fleet = Fleet(setup.ugvs, setup.uavs, full_s, setup.world.n_state, task_base)
        self.battery = battery_policy(setup.battery, self.fleet, setup.travel, cfg.time.dwell_s)
        self._planners = tuple(setup.planners.values())
        self._solve_to_plan = any(getattr(p, "reads_estimate", True) for p in setup.planners.values())
        """Whether a planner reads the estimate at every decision (the thesis' do); if none
        does, the estimate is refreshed on the :data:`REFRESH_GROWTH` schedule instead."""
        self._refreshed_at = 0
        self._paths = any(getattr(p, "plans_paths", False) for p in setup.planners.values())
        """Whether a batch is one path of the rover and the drone it was planned for (each
        beam's seconds counted from the previous one's poses, sweeps flown between them):
        then it stays with them (:meth:`Allocation.assign`)."""
        self.allocation = ALLOCATIONS[cfg.swarm.mode](self.fleet, setup.planners, setup.pairs, setup.travel,
                                                     cfg.time.dwell_s, self.battery)
        self._free = {True: setup.travel.ugv_graph.free, False: setup.travel.uav_graph.free}
        """The rovers' (ground: [iy, ix]) and the drones' ([iz, iy, ix]) free cells."""
        self.failures = 0
        self._consecutive_failures = 0
        self.reassigned = 0
        """Beams of lost vehicles' tasks given to other combinations."""

    # -- state ------------------------------------------------------------------------
    @property
    def measured(self) -> int:
        return self.recon.n_beams

    @property
    def estimate(self) -> np.ndarray:
        return self.recon.x

    @property
    def lost(self) -> set[str]:
        """Vehicles out of the mission (link or agent lost) until they are back."""
        return self.fleet.lost

    @property
    def done(self) -> bool:
        return self.measured >= self.target or (not self.fleet.tasks and self._remaining() <= 0)

    @property
    def stalled(self) -> bool:
        """Beams remain but no rover-drone combination is available to measure them."""
        return not self.done and not self.fleet.tasks and not self.allocation.combos()

    def solve(self) -> np.ndarray:
        """Bring the estimate up to date with every reading (the background removed), ppm."""
        self.background.refresh(self.recon)
        return self.recon.solve()

    def task(self, task_id: int) -> BeamTask:
        return self.fleet.tasks[task_id].task

    # -- events -----------------------------------------------------------------------
    def _clock(self, time_s: float) -> None:
        self.fleet.now_s = max(self.fleet.now_s, time_s)

    def start(self) -> list[Dispatch]:
        """Plan the first batches and dispatch the first task of every vehicle."""
        self._refill()
        return self._dispatch_idle()

    def on_measurement(self, m: Reading) -> tuple[Recorded, list[Dispatch]]:
        """Record a reading; return what the freed vehicles (and any idle ones) do next."""
        self._clock(m.time_s)
        t = self.fleet.tasks.get(m.task_id)
        if t is None:
            raise KeyError(f"unknown or finished task {m.task_id}")
        ugv, uav = self.fleet.vehicles[t.task.ugv_id], self.fleet.vehicles[t.task.uav_id]
        ugv.pos_m, uav.pos_m = self._in_free_space(True, m.ugv_m), self._in_free_space(False, m.uav_m)
        self.fleet.finish(m.task_id)
        if m.uav_battery_s is not None:
            self.battery.sync(uav, t, float(m.uav_battery_s))
        rec = self._record(m)
        if not rec.valid:
            self._count_failure()
        if self.done:
            self.solve()
            return rec, []
        if not self._lookahead:
            self._refill()
        return rec, self._dispatch_idle()

    @property
    def _lookahead(self) -> int:
        """Tasks a rover may still have when its next batch is planned (planners that set
        ``lookahead`` plan while the vehicles work, so that they need not wait for it; the
        information planner does not while it searches)."""
        return max(getattr(p, "lookahead", 0) for p in self._planners)

    def plan_ahead(self) -> list[Dispatch]:
        """With a planner that plans ahead (``lookahead``): plan the next batches, after the
        dispatches of :meth:`on_measurement` have gone out, and return what idle vehicles
        do next. A driver calls it after every measurement; otherwise it does nothing."""
        if not self._lookahead or self.done:
            return []
        self._refill()
        return self._dispatch_idle()

    def on_failed(self, task_id: int, time_s: float, reason: str = "") -> list[Dispatch]:
        """A task could not be carried out (unreachable, timed out, no line of sight)."""
        self._clock(time_s)
        self.fleet.finish(task_id)
        self._count_failure()
        self._refill()
        return self._dispatch_idle()

    def on_swapped(self, task_id: int, time_s: float, battery_s: float | None = None) -> list[Dispatch]:
        """Drone swap ``task_id`` is done: the drone stands on its pad with ``battery_s``
        (s, None: full)."""
        self._clock(time_s)
        v = next((v for v in self.fleet.vehicles.values() if v.swap == task_id), None)
        if v is None:
            raise KeyError(f"unknown or finished swap {task_id}")
        v.swap = None
        v.pos_m = v.home_m.copy()
        if v.idle:
            self.battery.on_pad(v, self.fleet.now_s, battery_s)
        self._refill()
        return self._dispatch_idle()

    def vehicle_lost(self, vehicle_id: str, time_s: float) -> tuple[list[int], list[Dispatch]]:
        """A vehicle dropped out (autopilot link or agent lost): its tasks go to the others.

        Returns the ids of the tasks taken from it (void from now on; their beams are
        re-assigned as new tasks where another rover-drone combination can take them), and
        of its battery swap if one was under way, and what the vehicles do next. In
        sections a lost pair's beams find no other combination: they are dropped and its
        section is planned no more."""
        self._clock(time_s)
        v = self.fleet.vehicles[vehicle_id]
        if vehicle_id in self.fleet.lost:
            return [], []
        self.fleet.lost.add(vehicle_id)
        swap = [v.swap] if v.swap is not None else []
        v.swap = None
        void = ([v.active] if v.active is not None else []) + list(v.queue)
        beams = [self.fleet.finish(task_id) for task_id in void]
        for t in beams:
            if self.allocation.assign(t.beam, t.task.ugv_id):
                self.reassigned += 1
        self._refill()
        return swap + void, self._dispatch_idle()

    def _in_free_space(self, ground: bool, pos_m) -> np.ndarray:
        """A reported position as the core plans from it: itself, or, where it lies outside
        the vehicle's free space (a GNSS fix metres off puts a rover into the map's border
        or a drone into an obstacle, where no path starts), the centre of the nearest free
        cell (a rover keeps its height). The beam's row is built from the position as
        reported, not from this."""
        pos = np.asarray(pos_m, float)
        ix, iy, iz = self.world.voxel_of(pos)
        free = self._free[ground]
        if free[(iy, ix) if ground else (iz, iy, ix)]:
            return pos
        cells = np.argwhere(free)[:, ::-1]  # (x, y[, z]) indices
        here = np.array([ix, iy] if ground else [ix, iy, iz])
        best = cells[np.argmin(((cells - here) ** 2).sum(axis=1))]
        centre = (best + 0.5) * self.world.voxel_m
        return np.array([centre[0], centre[1], pos[2]]) if ground else centre

    def vehicle_back(self, vehicle_id: str, pos_m, time_s: float) -> list[Dispatch]:
        """A lost vehicle is available again at ``pos_m`` (m)."""
        self._clock(time_s)
        if vehicle_id not in self.fleet.lost:
            return []
        self.fleet.lost.discard(vehicle_id)
        v = self.fleet.vehicles[vehicle_id]
        v.pos_m = self._in_free_space(v.ground, pos_m)
        v.plan_pos_m, v.plan_free_s = v.pos_m.copy(), self.fleet.now_s
        self._refill()
        return self._dispatch_idle()

    def place(self, vehicle_id: str, pos_m, battery_s: float | None = None) -> None:
        """Where a vehicle is before :meth:`start` (a restarted allocator: as its state
        reports it), m; for a drone also its flight time left, s (None: unknown, taken as
        full). A drone below half its hover height is taken to be on its pad."""
        v = self.fleet.vehicles[vehicle_id]
        if not v.idle or v.swap is not None:
            raise ValueError(f"place {vehicle_id}: only before start, while it has no task")
        v.pos_m = self._in_free_space(v.ground, pos_m)
        v.plan_pos_m = v.pos_m.copy()
        if not v.ground:
            v.plan_airborne = bool(float(pos_m[2]) > v.home_m[2] / 2)
            self.battery.place(v, battery_s)

    def skip_task_ids(self, below: int) -> None:
        """Number new tasks from the next multiple of 10**6 at or above ``below`` (a restarted
        allocator, above its predecessor's tasks, so that late messages about old tasks
        cannot be mistaken for new ones)."""
        if below > self.fleet.next_task:
            self.fleet.next_task = -(-below // 10**6) * 10**6

    def record(self, m: Reading) -> Recorded:
        """Add a reading that no current task asked for (a log replayed after an allocator
        restart, or a task of the previous allocator): no measurement is thrown away."""
        self._clock(m.time_s)
        return self._record(m)

    # -- internals --------------------------------------------------------------------
    def _record(self, m: Reading) -> Recorded:
        """The row is rebuilt from the actual poses; without line of sight there, the beam
        counts as failed, not recorded. A sweep reading that names the drone's positions at
        the device readings it averages (``uav_path_m``) is the mean of the beams to them:
        modelled as the one beam to the window's middle, a sharp plume's readings were off
        by up to a third, and the estimate fitted that error as gas (docs/results.md)."""
        path = np.asarray(m.uav_path_m, float).reshape(-1, 3) if m.uav_path_m else \
            np.asarray(m.uav_m, float)[None]
        rows = beam_rows(self.world, np.repeat(np.asarray(m.ugv_m, float)[None], len(path), axis=0), path,
                         self.traversal, self.max_range_m)
        if len(path) > 1:
            rows = rows.mean()
        valid = bool(rows.valid[0])
        if valid:
            self.background.add(self.recon, rows.rows, m.value, float(rows.length_m[0]))
            self._consecutive_failures = 0
            n = self.recon.n_beams
            if not self._solve_to_plan and n - self._refreshed_at >= max(REFRESH_BEAMS, REFRESH_GROWTH * n):
                self.solve()
                self._refreshed_at = n
        return Recorded(self.measured if valid else 0, valid, int(rows.n_voxels[0]),
                        float(rows.length_m[0]))

    def _count_failure(self):
        self.failures += 1
        self._consecutive_failures += 1
        if self._consecutive_failures > MAX_CONSECUTIVE_FAILURES:
            raise RuntimeError(f"{self._consecutive_failures} beams in a row failed; "
                               f"the planner's targets cannot be measured")

    def _remaining(self) -> int:
        return self.target - self.measured - len(self.fleet.tasks)

    def _dispatch_idle(self) -> list[Dispatch]:
        """What every vehicle that is free does next: its next task (a drone whose task was
        planned after a swap swaps first), else a swap, else a take-over."""
        out, f = [], self.fleet
        for v in f.vehicles.values():
            if v.active is not None or v.swap is not None or v.id in f.lost:
                continue
            if not v.ground and v.queue and f.tasks[v.queue[0]].swap:
                f.tasks[v.queue[0]].swap = False  # planned after a swap: swap first
                out.append(self.battery.start_swap(v, planned=True))
            elif v.queue:
                v.active = v.queue.popleft()
                out.append(Dispatch(v.id, f.tasks[v.active].task))
            elif not v.ground and self.battery.swap_now(v, self.allocation.one_at_a_time_swaps):
                out.append(self.battery.start_swap(v))
            elif not v.ground and (taken := self.allocation.idle_drone(v)) is not None:
                out.append(taken)
        return out

    def _refill(self) -> None:
        """Plan for every rover with nothing left to do (or with no more than the planner's
        ``lookahead`` tasks left: it is planned for while it works on them).

        A batch planned from an idle rover's position may go to vehicles that finish it
        sooner; the idle rover then plans again, up to ``_REPLANS`` times, so that it does
        not stand idle while beams remain."""
        f = self.fleet
        for ugv_id in f.ugv_ids:
            v = f.vehicles[ugv_id]
            partners = [a for g, a in self.allocation.combos() if g == ugv_id]
            for _ in range(_REPLANS):
                left = len(v.queue) + (v.active is not None)
                if not partners or left > self._lookahead or self._remaining() <= 0:
                    break
                uav = min((f.vehicles[u] for u in partners), key=self._drone_order(v))
                batch = self._plan(self.allocation.planner(ugv_id), v.plan_pos_m, uav.plan_pos_m)
                for beam in batch[:self._remaining()]:
                    self.allocation.assign(beam, ugv_id, uav.id if self._paths else None)
                f.next_batch += 1

    def _drone_order(self, rover):
        """Which drone a rover's next batch is planned with (the first by this key): the one
        that lets the batch start soonest, which cannot be before the rover's own queue
        ends; among those, the drone the rover works with now (its sweeps go on from
        where the last task left it), then the one free first."""
        f = self.fleet
        last = rover.queue[-1] if rover.queue else rover.active
        mate = f.tasks[last].task.uav_id if last in f.tasks else None
        return lambda a: (round(max(a.plan_free_s, rover.plan_free_s), 6), a.id != mate, a.plan_free_s)

    def _plan(self, planner, ugv_m, uav_m) -> list[PlannedBeam]:
        """A batch from the current estimate; beams planned and not yet measured count as
        crossings (M_i), so vehicles do not duplicate each other."""
        if self._solve_to_plan:
            self.solve()
        else:  # the planner solves when it needs to: from values with the current background
            self.background.refresh(self.recon)
        variance = self.recon.variance() if self.use_variance else None
        pending = tuple(t.beam for t in self.fleet.tasks.values())
        state = PlanState(self.recon.x, self.recon.crossings + self.fleet.pending, ugv_m, uav_m,
                          variance, self.recon, pending)
        return planner.plan(state, self.rng, self._remaining())
