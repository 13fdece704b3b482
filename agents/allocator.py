"""The allocator agent: drives the mission core over the bus and writes the run folder.

It waits until every agent of the mission is alive, starts the mission clock, turns the
core's dispatches into goals (to vehicles) and tasks (to the rover's sensor), and feeds
measurements and failures back into the core. Handling is idempotent by (sensor, seq).
"""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np

from agents.base import Agent, MissionClock
from swarm import protocol
from swarm.errors import InputError
from swarm.mission import BeamTask, Dispatch, Reading
from swarm.tally import RunTally


DRAIN_S = 0.5
"""Wall seconds the allocator keeps recording readings after it has sent the stop."""
TAKEOVER_QUERIES = 3
"""Liveliness queries (2 s each) a restarted allocator makes before it counts an agent gone."""


class _View:
    """Where the allocator last heard a vehicle was, and a drone's battery (its odometer is
    in the tally, as the vehicle reports it at arrival)."""

    def __init__(self, vid: str, pos_m):
        self.id, self.pos_m = vid, np.asarray(pos_m, float)
        self.battery_s: float | None = None

    def heard(self, state: protocol.VehicleState) -> None:
        self.pos_m, self.battery_s = np.array(state.pos_m), state.battery_s


class AllocatorAgent(Agent):
    """Parameters
    ----------
    setup : swarm.build.Setup
    mission : swarm.mission.Mission
    run : swarm.runlog.RunFolder or None
    expected : list of (role, id) that must be alive before the start
    sensor_ugv : dict of sensor id -> rover id
        A sensor that disappears takes its rover out of the mission with it.
    truth : (n_state,) or None
        Ground truth, for the plume error in simulated missions (None in the field).
    poses : sim.gnss.PoseErrors or None
        A simulated mission's pose errors, which its sensors added to the poses they
        report: beams.csv then also gets the true ones (``true_of_reported``).
    plume : sim.leaks.MeanderingPlume or None
        A simulated plume that moves (swarm.tally.RunTally).
    """

    def __init__(self, bus, keys, setup, mission, run, expected, clock: MissionClock, speedup: float,
                 log_dir=None, on_progress=None, sensor_ugv: dict | None = None, truth=None, poses=None,
                 plume=None):
        super().__init__("allocator", "allocator", bus, keys, log_dir)
        self.setup, self.mission, self.run_folder = setup, mission, run
        self.expected, self.clock, self.speedup = expected, clock, speedup
        self.on_progress = on_progress
        self.views = {v: _View(v, p) for v, p in {**setup.ugvs, **setup.uavs}.items()}
        self._seen: set[tuple[str, int]] = set()
        self._sent_tasks: dict[int, BeamTask] = {}
        """Task id -> the BeamTask its sensor was sent (sent again if a drone takes it over)."""
        self._dispatched: dict[int, float] = {}
        self._swaps: dict[int, float] = {}
        """Battery swaps ordered and not yet reported done: id -> mission time sent."""
        self.tally = RunTally(setup, mission, truth, run, plume=plume)
        self.poses = poses
        if run is not None:  # the mission's events go to the run folder, for the crew
            self.events = run.events
        self.interrupted = False
        self.wall_s = 0.0
        self.sensor_ugv = sensor_ugv or {}
        self.vehicles_lost = 0
        self._stall_logged = False
        self.replayed = 0
        self.time_limited = False
        self._stopped = False
        self.readings = 0
        """Distinct valid readings heard of (live or replayed): all of them are in the estimate."""
        self._estimate_due: tuple | None = None
        """(beam, time_s, plume error) of the estimate not yet published; None if it was."""
        self._estimate_sent = -math.inf

    async def wait_for_agents(self, stop: asyncio.Event) -> None:
        want = {self.keys.alive(role, aid) for role, aid in self.expected}
        deadline = time.monotonic() + self.setup.cfg.runtime.startup_timeout_s
        while not stop.is_set():
            alive = set(await self.bus.alive(self.keys.alive_all()))
            missing = want - alive
            if not missing:
                return
            if time.monotonic() > deadline:
                names = ", ".join(sorted("/".join(k.split("/")[-2:]) for k in missing))
                raise InputError(f"allocator: agents not alive after "
                                 f"{self.setup.cfg.runtime.startup_timeout_s:.0f} s: {names}")
            await asyncio.sleep(0.05)

    async def run(self, stop: asyncio.Event) -> dict:
        t_wall = time.perf_counter()
        await self.claim()
        meas = self.subscribe(self.keys.measurement())
        status = [self.subscribe(self.keys.status(k)) for k in ("ugv", "uav")]
        sensor_status = self.subscribe(self.keys.status("sensor"))
        states = [self.subscribe(self.keys.state(k), maxlen=8192) for k in ("ugv", "uav")]
        alive = self.bus.liveliness(self.keys.alive_all())
        self._entities.append(alive.subscriber)
        done = asyncio.Event()
        try:
            running = await self.mission_in_progress()
            if running is None:
                await self.wait_for_agents(stop)
                epoch = time.time() + 0.05
            else:  # a restarted allocator: same clock, estimate rebuilt from the sensors' logs
                epoch, self.speedup = running.epoch_s, running.speedup
            self.clock.start(epoch, self.speedup)
            self.started = protocol.Control("start", epoch, self.speedup, 0.0)
            self.serve_clock()
            self.publish(self.keys.control(), self.started)
            if running is None:
                self.log.info("all %d agents alive; mission started at x%.1f", len(self.expected), self.speedup)
                self.event("started", 0.0, agents=len(self.expected), speedup=self.speedup, epoch_s=epoch)
            else:
                await self._replay()
                # losing a vehicle re-plans and dispatches the others' tasks, and a vehicle
                # can only be placed while it has none: place first, then lose
                missing = await self._missing()
                await self._place_vehicles(skip=missing)
                for vid, why in missing.items():
                    self._lose(vid, why)
                self.log.warning("resumed the mission in progress at t=%.1f s: %d readings replayed from "
                                 "the sensors' logs, %d beams in the estimate", self.clock.now_s(),
                                 self.replayed, self.mission.measured)
                self.event("resumed", self.clock.now_s(), readings_replayed=self.replayed,
                           beams=self.mission.measured, epoch_s=epoch)
            self._dispatch(self.mission.start())
            bg = self.background
            bg.start(self._pump(meas, self._on_measurement, done), "measurement pump")
            for kind, inbox in zip(("ugv", "uav"), status):
                bg.start(self._pump(inbox, self._on_status, done), f"{kind} status pump")
            bg.start(self._pump(sensor_status, self._on_sensor_status, done), "sensor status pump")
            for kind, inbox in zip(("ugv", "uav"), states):
                bg.start(self._pump(inbox, self._on_state, done), f"{kind} state pump")
            bg.start(self._pump(alive, self._on_alive, done), "liveliness pump")
            bg.start(self._watchdog(done), "task watchdog")
            await bg.until(stop, done)
            self.interrupted = not done.is_set()
            await bg.cancel()
            if not self.interrupted:  # readings published while the last ones were handled
                await self._sweep_logs()
            self._stop_mission()
            if not self.interrupted:  # and those taken before the sensors heard the stop
                await self._drain(meas, DRAIN_S)
        finally:
            await self.background.cancel()
            self.wall_s = time.perf_counter() - t_wall
            self._stop_mission()
            self.close()
        return self.summary()

    def _publish_estimate(self) -> None:
        """The estimate as it stands (float32, 4 bytes a voxel: 15.7 kB for the 20 x 20 x 10
        world). Sent at most every ``runtime.estimate_period_s`` of wall time, and once at the
        end: after every beam it was most of the mission's bytes on the wire
        (docs/benchmarks.md, bytes on the wire); zlib would save only a tenth of it."""
        if self._estimate_due is None:
            return
        beam, t, err = self._estimate_due
        x = self.mission.estimate.astype("<f4").tobytes()
        self.publish(self.keys.estimate(), protocol.Estimate(beam, t, len(self.mission.estimate), x, err))
        self._estimate_due, self._estimate_sent = None, time.monotonic()

    def _stop_mission(self) -> None:
        if self._stopped:
            return
        self._stopped = True
        self._publish_estimate()  # the final one, if the last beams' went unsent
        self.publish(self.keys.control(), protocol.Control(
            "stop", self.clock.epoch_s if np.isfinite(self.clock.epoch_s) else 0.0, self.speedup,
            self.clock.now_s()))

    async def _drain(self, inbox, seconds: float) -> None:
        """Record the readings that still arrive for ``seconds`` (wall) after the stop."""
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            try:
                batch = await asyncio.wait_for(inbox.batch(), left)
            except asyncio.TimeoutError:
                return
            for key, payload, _ in batch:
                msg = self.decode(protocol.Measurement, key, payload)
                if msg is not None and (msg.sensor, msg.seq) not in self._seen:
                    self._record_untasked(msg, write_row=True)

    async def _pump(self, inbox, handler, done: asyncio.Event) -> None:
        """Feed ``handler(key, payload)`` (liveliness: ``handler(key, deleted)``)."""
        while not done.is_set():
            for key, payload, deleted in await inbox.batch():
                handler(key, deleted if inbox.liveliness else payload)
                if self.mission.done:
                    done.set()
                    return

    async def _watchdog(self, done: asyncio.Event) -> None:
        """Give up tasks that take longer than runtime.task_timeout_s on the mission clock."""
        limit = self.setup.cfg.runtime.task_timeout_s
        budget = self.setup.cfg.max_mission_time_s
        while not done.is_set():
            await asyncio.sleep(0.2)
            now = self.clock.now_s()
            if budget is not None and now >= budget:
                self.log.info("mission time budget of %.0f s used up with %d beams", budget, self.mission.measured)
                self.event("time_limited", now, beams=self.mission.measured)
                self.time_limited = True
                done.set()
                return
            for task_id, t0 in list(self._dispatched.items()):
                if now - t0 > limit:
                    self.log.warning("task %d timed out after %.0f s", task_id, now - t0)
                    self.event("task_timed_out", now, task_id=task_id)
                    self._dispatched.pop(task_id, None)
                    self._dispatch(self.mission.on_failed(task_id, now, "timeout"))
            for swap_id, t0 in list(self._swaps.items()):
                if now - t0 > limit:
                    self.log.warning("battery swap %d not reported after %.0f s: planning as if done",
                                     swap_id, now - t0)
                    self.event("swap_timed_out", now, task_id=swap_id)
                    self._swapped(swap_id, now, None)
            if self.mission.done:
                done.set()
            elif self.mission.stalled and not self._stall_logged:
                self._stall_logged = True
                self.log.error("no rover-drone combination is available (lost: %s); waiting for "
                               "vehicles to come back", ", ".join(sorted(self.mission.lost)))
                self.event("stalled", now, lost=sorted(self.mission.lost))

    # -- vehicles lost and back ---------------------------------------------------------
    def _lose(self, vid: str, why: str) -> None:
        if vid in self.mission.lost:
            return
        self.vehicles_lost += 1
        now = self.clock.now_s()
        void, new = self.mission.vehicle_lost(vid, now)
        for task_id in void:
            self._dispatched.pop(task_id, None)
            self._swaps.pop(task_id, None)
        self.log.warning("%s lost at t=%.1f s (%s): %d task(s) taken from it, %d reassigned so far",
                         vid, now, why, len(void), self.mission.reassigned)
        self.event("lost", now, vehicle=vid, why=why, tasks_voided=len(void))
        self._dispatch(new)

    def _back(self, vid: str, why: str) -> None:
        if vid not in self.mission.lost:
            return
        self._stall_logged = False
        self.log.info("%s back at t=%.1f s (%s)", vid, self.clock.now_s(), why)
        self.event("back", self.clock.now_s(), vehicle=vid, why=why)
        self._dispatch(self.mission.vehicle_back(vid, self.views[vid].pos_m, self.clock.now_s()))

    def _vehicle_of(self, role: str, aid: str) -> str | None:
        """The vehicle an agent stands for: itself, or a sensor's rover (None: the allocator)."""
        return self.sensor_ugv.get(aid) if role == "sensor" else aid if role in ("ugv", "uav") else None

    def _on_alive(self, key, deleted: bool) -> None:
        role, aid = str(key).split("/")[-2:]
        vid = self._vehicle_of(role, aid)
        if vid not in self.views:
            return
        if deleted:
            self._lose(vid, f"{role} agent {aid} gone from the bus")
        else:
            self._back(vid, f"{role} agent {aid} alive again")

    # -- handlers ---------------------------------------------------------------------
    def _dispatch(self, dispatches: list[Dispatch]) -> None:
        now = self.clock.now_s()
        for d in dispatches:
            t = d.task
            if d.is_swap:
                self._swaps[t.task_id] = now
                self.log.info("%s: home for a battery swap (%d)", d.vehicle_id, t.task_id)
                self.event("swap_ordered", now, vehicle=d.vehicle_id, task_id=t.task_id)
                self.publish(self.keys.goal("uav", d.vehicle_id), protocol.Goal(t.task_id, d.goal_m, None, now, True))
                continue
            if self._sent_tasks.get(t.task_id) != t:
                if t.task_id not in self._sent_tasks:
                    self._dispatched[t.task_id] = now
                else:
                    self.log.info("task %d taken over by %s", t.task_id, t.uav_id)
                    self.event("taken_over", now, task_id=t.task_id, uav_id=t.uav_id)
                self._sent_tasks[t.task_id] = t
                self.publish(self.keys.task(t.ugv_id),
                             protocol.Task(t.task_id, t.batch_id, t.ugv_id, t.uav_id, t.ugv_goal_m,
                                           t.uav_goal_m, t.pattern, now))
            kind = "ugv" if d.is_ugv else "uav"
            face = None if d.is_ugv else t.ugv_goal_m
            self.publish(self.keys.goal(kind, d.vehicle_id), protocol.Goal(t.task_id, d.goal_m, face, now))

    def _swapped(self, swap_id: int, time_s: float, battery_s: float | None) -> None:
        if self._swaps.pop(swap_id, None) is not None:
            self._dispatch(self.mission.on_swapped(swap_id, time_s, battery_s))

    def _on_state(self, key, payload) -> None:
        msg = self.decode(protocol.VehicleState, key, payload)
        if msg and msg.id in self.views:
            self.views[msg.id].heard(msg)

    def _on_status(self, key, payload) -> None:
        msg = self.decode(protocol.Status, key, payload)
        if msg and msg.id in self.views:
            self.tally.odometer(msg.id, msg.distance_m)
            if msg.event == "swapped":
                self.tally.swapped()  # ordered or by the drone's own rule (task_id None)
                self.event("swapped", msg.time_s, vehicle=msg.id, task_id=msg.task_id, reason=msg.reason)
        if msg and msg.id in self.views and msg.event in ("unavailable", "available"):
            self.views[msg.id].pos_m = np.array(msg.pos_m)
            if msg.event == "unavailable":
                self._lose(msg.id, msg.reason or "unavailable")
            else:
                self._back(msg.id, "available again")
        elif msg and msg.task_id in self._swaps and msg.event in ("swapped", "failed"):
            if msg.event == "failed":
                self.log.warning("battery swap %d of %s failed: %s", msg.task_id, msg.id, msg.reason)
                self.event("swap_failed", msg.time_s, vehicle=msg.id, task_id=msg.task_id, reason=msg.reason)
            self._swapped(msg.task_id, msg.time_s, self.views[msg.id].battery_s)
        elif msg and msg.event == "failed" and msg.task_id in self._dispatched:
            self.log.warning("task %d failed at %s: %s", msg.task_id, msg.id, msg.reason)
            self.event("task_failed", msg.time_s, task_id=msg.task_id, vehicle=msg.id, reason=msg.reason)
            self._dispatched.pop(msg.task_id, None)
            self._dispatch(self.mission.on_failed(msg.task_id, msg.time_s, msg.reason))

    def _on_sensor_status(self, key, payload) -> None:
        """A rover's sensor reports its device failed or reading again: the rover leaves the
        mission or comes back, by the same path as a vehicle whose link is lost."""
        msg = self.decode(protocol.Status, key, payload)
        ugv = self.sensor_ugv.get(msg.id) if msg else None
        if ugv is None or ugv not in self.views:
            return
        if msg.event == "unavailable":
            self._lose(ugv, f"sensor {msg.id}: {msg.reason}")
        elif msg.event == "available":
            self._back(ugv, f"sensor {msg.id} reads again")

    def _on_measurement(self, key, payload) -> None:
        msg = self.decode(protocol.Measurement, key, payload)
        if msg is None or (msg.sensor, msg.seq) in self._seen:
            return
        if msg.sweep or msg.task_id not in self._dispatched:
            # a sweep's reading adds a beam and leaves its task open; any other reading no
            # task waits for was voided, timed out, or asked for by the previous allocator
            self._record_untasked(msg, write_row=True, pattern="sweep" if msg.sweep else "untasked")
            return
        self._seen.add((msg.sensor, msg.seq))
        self._dispatched.pop(msg.task_id)
        task = self.mission.task(msg.task_id)
        if not msg.valid:
            self.tally.invalid(msg.cause or "no_line_of_sight")
            self._dispatch(self.mission.on_failed(msg.task_id, msg.time_s, msg.cause or "no line of sight"))
            return
        self.readings += 1
        reading = Reading(msg.task_id, msg.ugv_m, msg.uav_m, msg.value, msg.time_s, self.views[msg.uav_id].battery_s)
        rec, new = self.mission.on_measurement(reading)
        if rec.valid:
            self._row(msg, reading, task.pattern, rec)
        self._dispatch(new)
        # plan the next batches once these goals have reached the vehicles, which may share
        # this event loop: they drive on while the planner computes
        asyncio.get_running_loop().call_later(0.005, self._plan_ahead)

    def _plan_ahead(self) -> None:
        try:
            self._dispatch(self.mission.plan_ahead())
        except Exception as exc:  # a callback, not a task: report it as the tasks' crashes are
            self.background.fail("planning ahead", exc)

    def _record_untasked(self, msg: protocol.Measurement, write_row: bool, pattern: str = "untasked") -> None:
        """A reading no current task waits for (or a sweep's) still goes into the estimate, once."""
        if msg.sensor not in self.sensor_ugv or msg.ugv_id not in self.views or msg.uav_id not in self.views:
            self.rejected += 1
            self.log.warning("measurement %s/%d names vehicles or a sensor not in this mission: dropped",
                             msg.sensor, msg.seq)
            return
        self._seen.add((msg.sensor, msg.seq))
        if not msg.valid:
            self.tally.invalid(msg.cause or "no_line_of_sight")
            return
        self.readings += 1
        reading = Reading(msg.task_id, msg.ugv_m, msg.uav_m, msg.value, msg.time_s, uav_path_m=msg.uav_path_m)
        rec = self.mission.record(reading)
        if rec.valid and write_row:
            self._row(msg, reading, pattern, rec)

    async def _replay(self) -> None:
        """Rebuild the estimate from every sensor's durable log (a restarted allocator)."""
        written = {(r["ugv_id"], r["uav_id"], round(float(r["time_s"]), 3))
                   for r in (self.run_folder.rows_before if self.run_folder is not None else [])}
        self.tally.resume(self.run_folder.rows_before if self.run_folder is not None else [])
        logged = await self._logged()
        for m in logged:
            if (m.sensor, m.seq) not in self._seen:
                self._record_untasked(m, write_row=(m.ugv_id, m.uav_id, round(m.time_s, 3)) not in written)
        self.replayed = len(logged)
        self.mission.skip_task_ids(1 + max((m.task_id for m in logged), default=-1))

    async def _missing(self) -> dict[str, str]:
        """At a takeover: the vehicles whose agent (or rover's sensor agent) died while no
        allocator was watching, each with why. A token not heard is asked for again, up to
        :data:`TAKEOVER_QUERIES` times: a session that has just connected, on a busy
        machine, heard no token at all in one second and lost every vehicle."""
        alive: set[str] = set()
        for _ in range(TAKEOVER_QUERIES):
            alive |= set(await self.bus.alive(self.keys.alive_all(), timeout_s=2.0))
            if all(self.keys.alive(role, aid) in alive for role, aid in self.expected):
                break
        missing = {}
        for role, aid in self.expected:
            vid = self._vehicle_of(role, aid)
            if self.keys.alive(role, aid) not in alive and vid in self.views and vid not in missing:
                missing[vid] = f"{role} agent {aid} not on the bus at the takeover"
        return missing

    async def _place_vehicles(self, skip=()) -> None:
        """At a takeover: plan from where the vehicles are and what batteries they have
        (their states, queried at once), not from their start; ``skip`` those not there."""
        vids = [v for v in self.views if v not in self.mission.lost and v not in skip]
        keys = [self.keys.state("ugv" if v in self.setup.ugvs else "uav", v) for v in vids]
        replies = await asyncio.gather(*(self.bus.get(key, timeout_s=3.0) for key in keys))
        for vid, key, payloads in zip(vids, keys, replies):
            states = [m for m in (self.decode(protocol.VehicleState, key, p) for p in payloads) if m]
            if not states:
                self.log.warning("%s did not answer for its state at the takeover: planned from its start", vid)
                continue
            s = states[-1]
            self.views[vid].heard(s)
            self.tally.odometer(vid, s.distance_m)
            self.mission.place(vid, s.pos_m, s.battery_s)
            battery = "" if s.battery_s is None else f", {s.battery_s:.0f} s of battery"
            self.log.info("%s at (%.1f, %.1f, %.1f) m%s", vid, *s.pos_m, battery)
            self.event("placed", self.clock.now_s(), vehicle=vid, pos_m=list(s.pos_m), battery_s=s.battery_s)

    async def _logged(self) -> list[protocol.Measurement]:
        """Every reading in the sensors' durable logs, in time order."""
        logged = []
        for sensor in self.sensor_ugv:
            key = self.keys.log(sensor)
            logged += [m for m in (self.decode(protocol.Measurement, key, p)
                                   for p in await self.bus.get(f"{key}?since=0", timeout_s=2.0)) if m]
        return sorted(logged, key=lambda m: (m.time_s, m.sensor, m.seq))

    async def _sweep_logs(self) -> None:
        """At the end: readings still on their way are in the logs; none is left out."""
        late = [m for m in await self._logged() if (m.sensor, m.seq) not in self._seen]
        for m in late:
            self._record_untasked(m, write_row=True)
        if late:
            self.log.info("%d late reading(s) taken from the sensors' logs at the end", len(late))
            self.mission.solve()

    def _row(self, msg: protocol.Measurement, reading: Reading, pattern: str, rec) -> None:
        t = msg.time_s
        true_m = None if self.poses is None else (self.poses.true_of_reported(msg.ugv_id, msg.ugv_m, t),
                                                  self.poses.true_of_reported(msg.uav_id, msg.uav_m, t))
        self.tally.beam(rec, reading, pattern, msg.ugv_id, msg.uav_id, true_m)
        err = self.tally.plume_error
        self.views[msg.ugv_id].pos_m, self.views[msg.uav_id].pos_m = np.array(msg.ugv_m), np.array(msg.uav_m)
        self._estimate_due = (rec.beam, t, err)
        period = self.setup.cfg.runtime.estimate_period_s
        if time.monotonic() - self._estimate_sent >= period:
            self._publish_estimate()
        if self.on_progress:
            self.on_progress(rec.beam, self.setup.cfg.beams, err, t)
        if rec.beam % max(1, self.setup.cfg.beams // 10) == 0:
            self.log.info("beam %d/%d  plume error %s  mission time %.0f s", rec.beam, self.setup.cfg.beams,
                          "-" if err is None else f"{err:.4f}", t)

    def summary(self) -> dict:
        return self.tally.summary(
            self.wall_s, self.interrupted, runtime="zenoh", speedup=self.speedup,
            messages_rejected=self.rejected, vehicles_lost=self.vehicles_lost,
            tasks_reassigned=self.mission.reassigned, readings=self.readings,
            readings_replayed=self.replayed, time_limited=self.time_limited)
