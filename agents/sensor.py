"""The TDLAS sensor agent: one per rover, on the rover.

It learns its rover's tasks, waits until both the rover and the task's drone report
arrival, holds for the dwell time, then measures between the two vehicles' latest actual
poses, appends the reading to its durable log (fsync) and only then publishes it, numbered
per sensor. The log answers queries (``Keys.log``), so that a restarted allocator rebuilds
the estimate from it; a restarted sensor continues its numbering from it.

With sweeps (``strategy.sweep``), once the rover has arrived it also reads while the drone
flies that task: it follows the drone's published states, and at the end of every sweep
window takes the mean of the device's readings at the drone's positions at their times
(interpolated between the states around them), as the fast simulator does.
"""

from __future__ import annotations

import asyncio

import numpy as np

from agents.base import Agent, MissionClock
from agents.journal import Journal
from swarm import protocol


class SensorAgent(Agent):
    """Sensor of rover ``ugv_id``.

    Parameters
    ----------
    tdlas : object with ``measure(ugv_m, uav_m) -> float | None``, or None
        The instrument (here ``sim.tdlas.SimTDLAS``). None: no instrument is attached (a
        field mission, which names no plume to simulate, before a device driver exists):
        the agent runs, but takes no reading, and the allocator gives each task up after
        ``runtime.task_timeout_s``.
    dwell_s : float
        Mission seconds from both arrivals to the reading.
    sweep : (window_s, spec, track_rate_dps) or None
        With sweeps: the sweep window (s), the device's specification (its reading times)
        and the pan-tilt limit (deg/s); None: no sweeps.
    """

    def __init__(self, sid: str, ugv_id: str, bus, keys, tdlas, dwell_s: float, clock: MissionClock,
                 log_dir=None, sweep=None):
        super().__init__("sensor", sid, bus, keys, log_dir)
        self.ugv_id, self.tdlas, self.dwell_s, self.clock = ugv_id, tdlas, dwell_s, clock
        self.seq = 0
        self._tasks: dict[int, protocol.Task] = {}
        self._arrived: set[tuple[str, int]] = set()
        self._poses: dict[str, tuple[float, float, float]] = {}
        self._measuring: set[int] = set()
        self._sweeping: set[int] = set()
        self.sweep = sweep
        self.journal: Journal | None = None
        self._warned = False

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
        running = await self.mission_in_progress()
        if running is not None:
            self._begin(running)
            self.log.info("joined the mission in progress at t=%.1f s", self.clock.now_s())
        self._entities.append(self.bus.queryable(self.keys.log(self.id), self._answer_log, many=True))
        self.serve_clock()
        self._stop = stop
        for inbox, handler in inboxes:
            self.background.start(self._pump(inbox, handler), f"{handler.__name__} pump")
        try:
            await self.background.until(stop)
        finally:
            await self.background.cancel()  # the pumps, and the readings not yet taken
            self.close()
            if self.journal is not None:
                self.journal.close()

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

    def _on_status(self, key, payload) -> None:
        msg = self.decode(protocol.Status, key, payload)
        if msg is None:
            return
        if msg.event == "arrived":
            self._poses[msg.id] = msg.pos_m
            self._arrived.add((msg.id, msg.task_id))
            self._check(msg.task_id)
            t = self._tasks.get(msg.task_id)
            if self.sweep and self.tdlas is not None and t is not None and msg.id == t.ugv_id \
                    and (t.uav_id, t.task_id) not in self._arrived and t.task_id not in self._sweeping:
                self._sweeping.add(t.task_id)
                self.background.start(self._sweep(t), f"sweep of task {t.task_id}")
        elif msg.task_id in self._tasks:
            self._tasks.pop(msg.task_id, None)  # the allocator handles the failure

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
        from swarm.sensors import line_of_sight_rate_dps, sample_times

        window_s, spec, track_dps = self.sweep
        key = self.keys.state("uav", t.uav_id)
        inbox = self.bus.subscribe(key, 256)
        rover, drone = await asyncio.gather(self._pose_now("ugv", t.ugv_id), self._pose_now("uav", t.uav_id))
        rover = np.array(rover)
        times, poses = [self.clock.now_s()], [drone]
        end = times[0] + window_s
        try:
            while t.task_id in self._tasks:   # until the task's own reading
                for k, payload, _ in await inbox.batch():
                    msg = self.decode(protocol.VehicleState, k, payload)
                    if msg is not None and msg.task_id == t.task_id and msg.time_s > times[-1]:
                        times.append(msg.time_s)
                        poses.append(msg.pos_m)
                while times[-1] >= end and t.task_id in self._tasks:
                    at = np.array([[np.interp(s, times, [p[i] for p in poses]) for i in range(3)]
                                   for s in np.r_[end - window_s, sample_times(end, window_s, spec),
                                                  end, end - 0.5 * window_s]])
                    moving = np.linalg.norm(at[-2] - at[0]) > 1e-3   # a stopped drone adds nothing
                    if moving and line_of_sight_rate_dps(rover, at[0], at[-2], window_s) <= track_dps:
                        value, _ = self.tdlas.read_window(rover, at[1:-2])
                        if value is not None:
                            self._publish(t, tuple(rover), tuple(at[-1]), value, end, sweep=True)
                    end += window_s
                del times[:-2], poses[:-2]   # the last two bracket the next window's start
        finally:
            inbox.subscriber.undeclare()
            self._sweeping.discard(t.task_id)

    def _publish(self, t: protocol.Task, ugv_m, uav_m, value, time_s: float, sweep: bool = False) -> None:
        """Number a reading, put it on disk, then on the bus."""
        self.seq += 1
        msg = protocol.Measurement(self.id, self.seq, t.task_id, t.ugv_id, t.uav_id, ugv_m, uav_m,
                                   0.0 if value is None else float(value), value is not None,
                                   time_s, sweep)
        payload = protocol.encode(msg)
        if self.journal is not None:
            self.journal.append(payload)  # on disk before anyone hears of it
        self.bus.put(self.keys.measurement(self.id, self.seq), payload)

    async def _measure(self, t: protocol.Task) -> None:
        await self.clock.sleep(self.dwell_s)
        ugv_m, uav_m = await asyncio.gather(self._pose_now("ugv", t.ugv_id), self._pose_now("uav", t.uav_id))
        value = self.tdlas.measure(np.array(ugv_m), np.array(uav_m))
        self._publish(t, ugv_m, uav_m, value, self.clock.now_s())
        self._tasks.pop(t.task_id, None)
        self._arrived.discard((t.ugv_id, t.task_id))
        self._arrived.discard((t.uav_id, t.task_id))
        self._measuring.discard(t.task_id)
