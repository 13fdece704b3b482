"""The rover and drone agents: goals in, state and arrival out, around one driver.

Rover and drone share this loop; the drone adds take-off, facing the rover, and the battery
rule of the fast simulator (before a goal: if the move, the dwell, the way home and the
landing would end below the reserve, go home, land, swap, take off, then go).
"""

from __future__ import annotations

import asyncio

import numpy as np

from agents.base import Agent, MissionClock
from agents.drivers.base import DriverError
from swarm import protocol
from swarm.config import MissionConfig
from swarm.world import World


class VehicleAgent(Agent):
    """One rover (``kind="ugv"``) or drone (``kind="uav"``).

    Parameters
    ----------
    kind : {"ugv", "uav"}
    vid : str
    driver : agents.drivers.base.Driver
    motion : sim.kinematics.Motion or None
        Travel-time estimates for the drone's battery rule.
    cfg : MissionConfig
    world : World
        For the geofence: goals outside the area, in obstacles or below the drone's lowest
        layer are refused, whatever the allocator says.
    """

    def __init__(self, kind: str, vid: str, bus, keys, driver, motion, cfg: MissionConfig, world: World,
                 clock: MissionClock, log_dir=None):
        super().__init__(kind, vid, bus, keys, log_dir)
        self.kind, self.driver, self.motion, self.cfg, self.world = kind, driver, motion, cfg, world
        self.clock = clock
        self.mode = "idle"
        self.task_id: int | None = None
        self._move: asyncio.Task | None = None
        self.goals_refused = 0

    # -- geofence ---------------------------------------------------------------------
    def refuse(self, goal: protocol.Goal) -> str | None:
        """Why a goal must not be flown, or None."""
        p = np.asarray(goal.pos_m)
        size = np.array(self.world.size_m)
        if (p < 0).any() or (p >= size).any():
            return f"goal {goal.pos_m} outside the area 0..{tuple(size)} m"
        ix, iy, iz = self.world.voxel_of(p)
        if self.kind == "ugv":
            if iz != 0 or not self.world.ugv_free[iy, ix]:
                return f"goal {goal.pos_m} is not a free ground cell"
        elif not self.world.uav_free[iz, iy, ix]:
            return f"goal {goal.pos_m} is in an obstacle or below the safe altitude"
        return None

    # -- loops ------------------------------------------------------------------------
    async def run(self, stop: asyncio.Event) -> None:
        goals = self.subscribe(self.keys.goal(self.kind, self.id))  # before the claim, as the sensor
        control = self.subscribe(self.keys.control())
        await self.claim()
        # the current state on request: sensors read the pose at the instant they measure
        self._entities.append(self.bus.queryable(self.keys.state(self.kind, self.id),
                                                 lambda: protocol.encode(self.state())))
        try:
            await self.driver.connect(self.background)  # a crash of its stream ends this agent too
        except DriverError as exc:
            self.log.error("cannot reach the vehicle: %s", exc)
            await self.driver.close()  # its heartbeats already run
            self.close()
            raise DriverError(f"{self.kind} {self.id}: {exc}") from None
        try:
            running = await self.mission_in_progress()
            if running is not None:
                self.clock.start(running.epoch_s, running.speedup)
                self.started = running
                self.log.info("joined the mission in progress at t=%.1f s", self.clock.now_s())
                self.event("joined", self.clock.now_s())
            else:
                starter = self.background.start(self._wait_start(control, stop), "wait for the start")
                await self.background.until(stop, starter)
                starter.cancel()
                if stop.is_set():
                    return
            self.serve_clock()
            self.log.info("mission started; clock x%.1f", self.clock.speedup)
            allocator = self.bus.liveliness(self.keys.alive("allocator", "allocator"))
            self._entities.append(allocator.subscriber)
            self.background.start(self._publish_state(stop), "state publisher")
            self.background.start(self._goals(goals), "goal handler")
            self.background.start(self._watch_link(), "link watch")
            self.background.start(self._watch_allocator(allocator), "allocator watch")
            self.background.start(self._until_stop(control, stop), "stop watch")
            await self.background.until(stop)
        finally:
            await self.background.cancel()
            await self.driver.close()
            self.close()

    async def _wait_start(self, control, stop: asyncio.Event) -> None:
        while not stop.is_set():
            for key, payload, _ in await control.batch():
                msg = self.decode(protocol.Control, key, payload)
                if msg and msg.command == "start":
                    self.clock.start(msg.epoch_s, msg.speedup)
                    self.started = msg
                    return
                if msg and msg.command == "stop":
                    stop.set()
                    return

    async def _until_stop(self, control, stop: asyncio.Event) -> None:
        while True:
            for key, payload, _ in await control.batch():
                msg = self.decode(protocol.Control, key, payload)
                if msg and msg.command == "stop":
                    self.log.info("mission stopped at t=%.1f s", self.clock.now_s())
                    stop.set()
                    return

    def state(self) -> protocol.VehicleState:
        p = self.driver.pose()
        return protocol.VehicleState(self.id, self.kind, self.clock.now_s(), p.pos_m, p.yaw_rad,
                                     self.mode, self.task_id, self.driver.distance_m(),
                                     self.driver.battery_s())

    async def _publish_state(self, stop) -> None:
        key = self.keys.state(self.kind, self.id)
        async for _ in self.driver.poses(self.cfg.runtime.state_rate_hz):
            if stop.is_set():
                return
            self.publish(key, self.state())

    async def _goals(self, goals) -> None:
        while True:
            latest = None
            for key, payload, _ in await goals.batch():
                msg = self.decode(protocol.Goal, key, payload)
                if msg is not None:
                    latest = msg  # a newer goal replaces an older one
            if latest is None:
                continue
            if self.mode == "unavailable":
                self._status(latest.task_id, "failed", "vehicle unavailable: autopilot link lost")
                continue
            why = self.refuse(latest)
            if why:
                self.goals_refused += 1
                self.log.warning("refused goal of task %d: %s", latest.task_id, why)
                self.event("goal_refused", self.clock.now_s(), task_id=latest.task_id, why=why)
                self._status(latest.task_id, "failed", f"geofence: {why}")
                continue
            if self._move is not None:
                self._move.cancel()
            # with the allocator's events, the record that no vehicle flies a voided goal
            self.event("goal", self.clock.now_s(), task_id=latest.task_id, sent_s=latest.time_s, swap=latest.swap)
            self._move = self.background.start(self._go(latest), f"move for task {latest.task_id}")

    def _halt(self) -> None:
        """Give up the current move and hold where the vehicle is."""
        if self._move is not None:
            self._move.cancel()
            self._move = None
        self.driver.hold()

    async def _watch_link(self, period_s: float = 0.1) -> None:
        """Report the vehicle unavailable while its driver's link is down, and back after.

        While unavailable the agent commands nothing: a MAVLink autopilot falls back on its
        own offboard-loss failsafe (hold or return), never on a stale goal."""
        while True:
            await asyncio.sleep(period_s)
            if not self.driver.linked() and self.mode != "unavailable":
                self._halt()
                self.log.warning("autopilot link lost (task %s): vehicle unavailable", self.task_id)
                self.event("link_lost", self.clock.now_s(), task_id=self.task_id)
                self.mode = "unavailable"
                self._status(self.task_id, "unavailable", "autopilot link lost")
                self.task_id = None
            elif self.driver.linked() and self.mode == "unavailable":
                self.log.info("autopilot link back: vehicle available")
                self.event("link_back", self.clock.now_s())
                self.mode = "idle"
                self._status(None, "available")

    async def _watch_allocator(self, inbox) -> None:
        """Without the allocator (gone, or this agent cut off from the bus) hold: never fly
        on to a goal that may have been given to someone else meanwhile."""
        while True:
            for _, _, deleted in await inbox.batch():
                if deleted:
                    self._halt()
                    if self.mode != "unavailable":
                        self.mode = "idle"
                    self.log.warning("allocator gone from the bus (task %s): holding for new goals", self.task_id)
                    self.event("allocator_gone", self.clock.now_s(), task_id=self.task_id)
                else:
                    self.log.info("allocator on the bus")

    def _status(self, task_id: int | None, event: str, reason: str = "") -> None:
        self.publish(self.keys.state(self.kind, self.id), self.state())
        self.publish(self.keys.status(self.kind, self.id),
                     protocol.Status(self.id, task_id, event, self.driver.pose().pos_m,
                                     self.clock.now_s(), reason, self.driver.distance_m()))

    async def _go(self, goal: protocol.Goal) -> None:
        self.task_id, self.mode = goal.task_id, "moving"
        try:
            if goal.swap:
                await self._swap_battery(f"swap {goal.task_id}")
                self._status(goal.task_id, "swapped")
                return
            if self.kind == "uav":
                await self._battery_rule(goal)
            await self.driver.arm_takeoff()  # a rover arms (and enters offboard); a drone also climbs
            self.mode = "moving"
            if not self.driver.follows_paths:  # an autopilot flies straight: give it the path
                here = self.driver.pose()
                for wp in self.motion.path(np.array(here.pos_m), np.asarray(goal.pos_m))[1:-1]:
                    wp = np.r_[wp, here.z_m] if len(wp) == 2 else wp
                    await self.driver.go_to(tuple(wp), None, 0.5)
            await self.driver.go_to(goal.pos_m, goal.face_m, self.cfg.time.arrival_m)
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # DriverError, Unreachable, ...: the task fails, the agent goes on
            self.log.warning("task %d failed: %s", goal.task_id, exc)
            self.event("task_failed", self.clock.now_s(), task_id=goal.task_id, reason=str(exc)[:120])
            self.mode = "idle"
            self._status(goal.task_id, "failed", f"{type(exc).__name__}: {exc}"[:120])
            return
        self.mode = "arrived"
        self.event("arrived", self.clock.now_s(), task_id=goal.task_id)
        self._status(goal.task_id, "arrived")

    async def _battery_rule(self, goal: protocol.Goal) -> None:
        d = self.driver
        if not d.airborne:
            return
        here = d.pose()
        lift = self.motion.vertical_s(float(d.home_m[2]))
        face = None if goal.face_m is None else np.asarray(goal.face_m)
        leg = self.motion.leg(np.array(here.pos_m), np.asarray(goal.pos_m), here.yaw_rad, face_m=face)
        back = self.motion.leg(np.asarray(goal.pos_m), d.home_m, leg.heading_rad)
        need = leg.duration_s + self.cfg.time.dwell_s + back.duration_s + lift
        if d.battery_s() - need >= self.cfg.uav.reserve_s:
            return
        await self._swap_battery(f"before task {goal.task_id}")
        self._status(None, "swapped", f"own battery rule, before task {goal.task_id}")

    async def _swap_battery(self, why: str) -> None:
        """Home, land, swap; the drone stays on its pad until its next goal."""
        d = self.driver
        if self.kind != "uav":
            raise DriverError("only a drone swaps batteries")
        self.log.info("battery %.0f s left: home for a swap (%s)", d.battery_s(), why)
        self.event("swap_home", self.clock.now_s(), battery_s=d.battery_s(), why=why)
        if d.airborne:
            self.mode = "returning"
            await d.return_home()
            await d.land()
        self.mode = "landed"
        await d.swap_battery()
        self.log.info("battery swapped at t=%.1f s", self.clock.now_s())
        self.event("swapped", self.clock.now_s(), battery_s=d.battery_s())
