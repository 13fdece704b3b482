"""The TDLAS sensor agent: one per rover, on the rover.

It learns its rover's tasks, waits until both the rover and the task's drone report
arrival, holds for the dwell time, then measures between the two vehicles' latest actual
poses, appends the reading to its durable log (fsync) and only then publishes it, numbered
per sensor. The log answers queries (``Keys.log``), so that a restarted allocator rebuilds
the estimate from it; a restarted sensor continues its numbering from it.

Its instrument is one of two kinds behind one interface (:class:`Instrument`), chosen by
the launcher from ``runtime.sensor``: the simulated TDLAS (``sim.tdlas.SimInstrument``) or
a device (``agents.drivers.tdlas.TdlasDevice``). The agent watches the instrument's health:
a device that fails (silent, garbage, checksum errors, stuck saturated) is one error line
in the agent's log and a ``Status(unavailable)`` on the sensor's status key, which takes the
rover out of the mission as a lost link would (its tasks are reassigned); ``available``
when it reads again.

With sweeps (``strategy.sweep``), once the rover has arrived it also reads while the drone
flies that task: it follows the drone's published states, and at the end of every sweep
window takes the mean of the instrument's readings of that window: a simulation's at the
drone's positions at their times (interpolated between the states around them), as the
fast simulator does; a device's, the lines it sent then, reported at the window's middle.
"""

from __future__ import annotations

import asyncio
import math
import time
from typing import Protocol

import numpy as np

from agents.base import Agent, MissionClock
from agents.journal import Journal
from swarm import protocol


HEALTH_PERIOD_S = 0.2
"""Wall seconds between two looks at the instrument's health."""
STILL_S = 0.1
"""Mission seconds between two looks at whether a rover that reported its arrival stands."""
REPEAT_S = 1.0
"""While the instrument is failed, its Status(unavailable) is sent again this often (wall
seconds): an allocator that (re)starts later still hears it."""


class Instrument(Protocol):
    """What the sensor agent needs of its TDLAS."""

    name: str
    """What the log calls it (a device: its link)."""

    async def start(self) -> "Instrument":
        """Open it (a device: its link)."""

    def health(self) -> str | None:
        """None while it reads, else why not (``silent``, ``garbage``, ``checksum``,
        ``saturated``)."""

    def describe(self, why: str) -> str:
        """``why`` in words, for the log (``no valid line for 2 s``)."""

    def read(self, ugv_id: str, uav_id: str, ugv_m, uav_m, time_s: float,
             wall_window: tuple[float, float]) -> tuple[float | None, str | None, tuple, tuple]:
        """The beam reading between the vehicles' poses (m, as they report them) at mission
        time ``time_s``, over the dwell ``wall_window`` (``time.monotonic`` seconds):
        ``(value in ppm·m, None, ugv_m, uav_m)``, or ``(None, cause, ...)`` for an invalid
        one; the poses the reading is reported at (a simulation may add pose errors)."""

    def read_window(self, ugv_id: str, uav_id: str, ugv_m, uav_samples_m, uav_mid_m,
                    time_s: float, wall_window: tuple[float, float]) -> tuple[float | None, str | None, tuple, tuple]:
        """With sweeps: the mean reading from the rover at ``ugv_m`` while the drone passed
        its sample positions (k, 3) in the window ending at mission time ``time_s``, over
        ``wall_window`` (``time.monotonic`` seconds; a device reads its lines of then, a
        simulation the sample positions), and the poses it is reported at (the rover's and
        ``uav_mid_m``, the window's middle), as :meth:`read`."""

    async def close(self) -> None:
        """Release it."""


class SensorAgent(Agent):
    """Sensor of rover ``ugv_id``.

    Parameters
    ----------
    tdlas : Instrument or None
        The instrument. None: none is attached (a simulated sensor in a mission that names
        no plume): the agent runs, but takes no reading, and the allocator gives each task
        up after ``runtime.task_timeout_s``.
    dwell_s : float
        Mission seconds from both arrivals to the reading.
    sweep : (window_s, spec, track_rate_dps) or None
        With sweeps: the sweep window (s), the device's specification (its reading times)
        and the pan-tilt limit (deg/s); None: no sweeps.
    """

    def __init__(self, sid: str, ugv_id: str, bus, keys, tdlas: Instrument | None, dwell_s: float,
                 clock: MissionClock, log_dir=None, sweep=None):
        super().__init__("sensor", sid, bus, keys, log_dir)
        self.ugv_id, self.tdlas, self.dwell_s, self.clock = ugv_id, tdlas, dwell_s, clock
        self.seq = 0
        self._tasks: dict[int, protocol.Task] = {}
        self._arrived: set[tuple[str, int]] = set()
        self._poses: dict[str, tuple[float, float, float]] = {}
        self._measuring: set[int] = set()
        self._sweeping: set[int] = set()
        self._read_at: dict[int, float] = {}
        """Mission time of a swept task's own reading: its sweep reads the windows before it."""
        self.sweep = sweep
        self.journal: Journal | None = None
        self._warned = False
        self.failed: str | None = None
        """Why the instrument is failed now (None: it reads)."""

    def _begin(self, start: protocol.Control) -> None:
        """Join the mission that ``start`` began: its clock, and its measurement log."""
        self.clock.start(start.epoch_s, start.speedup)
        if self.started is not None and self.started.epoch_s == start.epoch_s:
            return
        self.started = start
        if self.journal is not None:
            self.journal.close()
        self.journal = None
        if self.log_dir is None:
            self.log.warning("no log folder: measurements are not kept on disk")
            return
        self.journal = Journal(self.log_dir.parent / "measurements" / f"{self.id}-{int(start.epoch_s * 1000)}.mlog")
        if self.journal.dropped_bytes:
            self.log.warning("measurement log %s: dropped a damaged tail of %d bytes",
                             self.journal.path, self.journal.dropped_bytes)
        if self.journal.records:
            last = protocol.decode(protocol.Measurement, self.journal.records[-1])
            self.seq = last.seq
            self.log.info("measurement log %s: %d readings kept, continuing after seq %d",
                          self.journal.path, len(self.journal.records), self.seq)

    def _answer_log(self, params: dict) -> list[tuple[str, bytes]]:
        """Replies to a log query: every record with seq > ``since`` (Zenoh's thread)."""
        try:
            since = int(params.get("since", 0))
        except ValueError:
            since = 0
        records = list(self.journal.records) if self.journal is not None else []
        return [(self.keys.log(self.id, since + 1 + i), r) for i, r in enumerate(records[since:])]

    async def run(self, stop: asyncio.Event) -> None:
        # subscribed before the liveliness claim: the allocator starts the mission (and sends
        # the first tasks) as soon as it sees every token, so nothing after it may be missed
        inboxes = [
            (self.subscribe(self.keys.task(self.ugv_id)), self._on_task),
            (self.subscribe(self.keys.status("ugv", self.ugv_id)), self._on_status),
            (self.subscribe(self.keys.status("uav")), self._on_status),
            (self.subscribe(self.keys.control()), self._on_control),
        ]
        await self.claim()
        if self.tdlas is None:
            self.log.warning("no TDLAS instrument attached (the config names no plume to simulate): "
                             "no reading will be taken")
        else:
            await self.tdlas.start()
            self.log.info("instrument: %s", self.tdlas.name)
        running = await self.mission_in_progress()
        if running is not None:
            self._begin(running)
            self.log.info("joined the mission in progress at t=%.1f s", self.clock.now_s())
        self._entities.append(self.bus.queryable(self.keys.log(self.id), self._answer_log, many=True))
        self.serve_clock()
        self._stop = stop
        for inbox, handler in inboxes:
            self.background.start(self._pump(inbox, handler), f"{handler.__name__} pump")
        if self.tdlas is not None:
            self.background.start(self._watch(), "instrument health")
        try:
            await self.background.until(stop)
        finally:
            await self.background.cancel()  # the pumps, and the readings not yet taken
            self.close()
            if self.journal is not None:
                self.journal.close()
            if self.tdlas is not None:
                await self.tdlas.close()

    async def _watch(self) -> None:
        """Report the instrument failed (Status unavailable) and reading again (available)."""
        sent = 0.0
        while True:
            slept = time.monotonic()
            await asyncio.sleep(HEALTH_PERIOD_S)
            now = time.monotonic()
            if now - slept > 2 * HEALTH_PERIOD_S:
                # the event loop was held up (a long computation in this process: in one-process
                # runs, the planner): what the device sent meanwhile is not read yet
                continue
            why = self.tdlas.health()
            if why == self.failed and (why is None or now - sent < REPEAT_S):
                continue
            if why != self.failed:
                if why is not None:
                    self.log.error("TDLAS %s failed: %s (%s); rover %s reported unavailable, its tasks "
                                   "go to others", self.tdlas.name, self.tdlas.describe(why), why, self.ugv_id)
                    self.event("device_failed", self.clock.now_s(), why=why)
                else:
                    self.log.warning("TDLAS %s reads again (was %s): rover %s reported available",
                                     self.tdlas.name, self.failed, self.ugv_id)
                    self.event("device_back", self.clock.now_s(), was=self.failed)
                self.failed = why
            sent = now
            pos = self._poses.get(self.ugv_id, (0.0, 0.0, 0.0))
            self.publish(self.keys.status("sensor", self.id), protocol.Status(
                self.id, None, "available" if why is None else "unavailable", pos, self.clock.now_s(),
                "" if why is None else f"TDLAS {why}", 0.0))

    async def _pump(self, inbox, handler) -> None:
        while True:
            for key, payload, _ in await inbox.batch():
                handler(key, payload)

    def _on_control(self, key, payload) -> None:
        msg = self.decode(protocol.Control, key, payload)
        if msg and msg.command == "start":
            self._begin(msg)
        elif msg and msg.command == "stop":
            self._stop.set()

    def _on_task(self, key, payload) -> None:
        msg = self.decode(protocol.Task, key, payload)
        if msg and msg.ugv_id == self.ugv_id:
            self._tasks[msg.task_id] = msg
            self._check(msg.task_id)
            self._start_sweep(msg.task_id)   # the rover may have reported its arrival first

    def _on_status(self, key, payload) -> None:
        msg = self.decode(protocol.Status, key, payload)
        if msg is None:
            return
        if msg.event == "arrived":
            self._poses[msg.id] = msg.pos_m
            self._arrived.add((msg.id, msg.task_id))
            self._check(msg.task_id)
            self._start_sweep(msg.task_id)
        elif msg.task_id in self._tasks:
            self._tasks.pop(msg.task_id, None)  # the allocator handles the failure

    def _start_sweep(self, task_id: int) -> None:
        """With sweeps: read while the drone flies, once the task is known and its rover
        stands there (both messages can come first: a rover already at its cell reports its
        arrival within milliseconds of the goal)."""
        t = self._tasks.get(task_id)
        if self.sweep and self.tdlas is not None and t is not None and (t.ugv_id, task_id) in self._arrived \
                and (t.uav_id, task_id) not in self._arrived and task_id not in self._sweeping:
            self._sweeping.add(task_id)
            self.background.start(self._sweep(t), f"sweep of task {task_id}")

    def _check(self, task_id: int) -> None:
        t = self._tasks.get(task_id)
        if t is None or task_id in self._measuring:
            return
        if (t.ugv_id, task_id) in self._arrived and (t.uav_id, task_id) in self._arrived:
            if self.tdlas is None:
                if not self._warned:
                    self._warned = True
                    self.log.warning("task %d: both vehicles arrived, but no instrument: no reading", task_id)
                return
            self._measuring.add(task_id)
            self.background.start(self._measure(t), f"reading of task {task_id}")

    async def _pose_now(self, kind: str, vid: str):
        """The vehicle's pose now (queried), else the one it reported on arrival.

        Queried rather than subscribed: N sensors listening to M drones' 10 Hz states would
        cost N*M deliveries per tick for poses used once per beam."""
        key = self.keys.state(kind, vid)
        for payload in await self.bus.get(key, timeout_s=1.0):
            msg = self.decode(protocol.VehicleState, key, payload)
            if msg is not None:
                self._poses[vid] = msg.pos_m
        return self._poses[vid]

    async def _sweep(self, t: protocol.Task) -> None:
        """Sweep readings while the drone flies task ``t`` and the rover stands (module)."""
        from swarm.sensors import line_of_sight_rate_dps, reported_path, sample_times

        window_s, spec, track_dps = self.sweep
        key = self.keys.state("uav", t.uav_id)
        inbox = self.bus.subscribe(key, 256)
        # a rover reports arrival within time.arrival_m of its cell, still driving: the
        # sweep starts once it stands, as in the fast simulator, at the pose it stands at
        rover = await self._pose_now("ugv", t.ugv_id)
        while t.task_id in self._tasks:
            await self.clock.sleep(STILL_S)
            now = await self._pose_now("ugv", t.ugv_id)
            if math.dist(now, rover) < 1e-3:
                break
            rover = now
        drone = await self._pose_now("uav", t.uav_id)
        rover = np.array(rover)
        times, poses = [self.clock.now_s()], [drone]
        end = times[0] + window_s
        def last_window_end() -> float:
            if t.task_id in self._tasks:
                return math.inf
            return self._read_at.get(t.task_id, -math.inf)   # none after a failed task

        try:
            while True:   # until the task's own reading, and the windows before it
                done = t.task_id not in self._tasks
                # once done, the states already delivered: a sensor agent slower than the
                # drone's states (a loaded companion computer) still has windows to read
                for k, payload, _ in (inbox.take() if done else await inbox.batch()):
                    msg = self.decode(protocol.VehicleState, k, payload)
                    if msg is not None and msg.task_id == t.task_id and msg.time_s > times[-1]:
                        times.append(msg.time_s)
                        poses.append(msg.pos_m)
                while times[-1] >= end and end <= last_window_end():
                    at = np.array([[np.interp(s, times, [p[i] for p in poses]) for i in range(3)]
                                   for s in np.r_[end - window_s, sample_times(end, window_s, spec),
                                                  end, end - 0.5 * window_s]])
                    moving = np.linalg.norm(at[-2] - at[0]) > 1e-3   # a stopped drone adds nothing
                    if moving and line_of_sight_rate_dps(rover, at[0], at[-2], window_s) <= track_dps:
                        lag_s = (self.clock.now_s() - end) / self.clock.speedup   # wall s since the window
                        wall = time.monotonic() - lag_s
                        value, _, ugv_m, uav_m = self.tdlas.read_window(
                            t.ugv_id, t.uav_id, rover, at[1:-2], at[-1], end,
                            (wall - window_s / self.clock.speedup, wall))
                        if value is not None:
                            self._publish(t, ugv_m, uav_m, value, end, sweep=True,
                                          path=reported_path(at[1:-2], at[-1], uav_m))
                    end += window_s
                del times[:-2], poses[:-2]   # the last two bracket the next window's start
                if done:
                    break
        finally:
            inbox.subscriber.undeclare()
            self._sweeping.discard(t.task_id)
            self._read_at.pop(t.task_id, None)

    def _publish(self, t: protocol.Task, ugv_m, uav_m, value, time_s: float, sweep: bool = False,
                 cause: str | None = None, path=()) -> None:
        """Number a reading, put it on disk, then on the bus (``path``: a sweep reading's
        drone positions at its device readings, (k, 3))."""
        self.seq += 1
        msg = protocol.Measurement(self.id, self.seq, t.task_id, t.ugv_id, t.uav_id,
                                   tuple(map(float, ugv_m)), tuple(map(float, uav_m)),
                                   0.0 if value is None else float(value), value is not None,
                                   time_s, sweep, cause or "", tuple(path))
        payload = protocol.encode(msg)
        if self.journal is not None:
            self.journal.append(payload)  # on disk before anyone hears of it
        self.bus.put(self.keys.measurement(self.id, self.seq), payload)

    async def _measure(self, t: protocol.Task) -> None:
        t0 = time.monotonic()
        await self.clock.sleep(self.dwell_s)
        t1 = time.monotonic()
        ugv_m, uav_m = await asyncio.gather(self._pose_now("ugv", t.ugv_id), self._pose_now("uav", t.uav_id))
        time_s = self.clock.now_s()
        value, cause, ugv_m, uav_m = self.tdlas.read(t.ugv_id, t.uav_id, ugv_m, uav_m, time_s, (t0, t1))
        if cause is not None:
            self.log.info("task %d: invalid reading (%s)", t.task_id, cause)
        self._publish(t, ugv_m, uav_m, value, time_s, cause=cause)
        if t.task_id in self._sweeping and cause is None:
            self._read_at[t.task_id] = time_s
        self._tasks.pop(t.task_id, None)
        self._arrived.discard((t.ugv_id, t.task_id))
        self._arrived.discard((t.uav_id, t.task_id))
        self._measuring.discard(t.task_id)
