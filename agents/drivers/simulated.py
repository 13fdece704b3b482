"""The simulated driver: a vehicle that follows ``sim.kinematics`` trajectories in
mission time (a simulation, documented as such).

Moves start at rest from the current pose; the pose at any instant is the trajectory's at
that mission time, so the simulated vehicles move exactly as in the fast simulator. A
drone drains its battery while airborne and swaps it on its pad (``swap_battery``).
"""

from __future__ import annotations

import asyncio
from typing import AsyncIterator

import numpy as np

from agents.base import MissionClock
from agents.drivers.base import DriverError
from sim.kinematics import Battery, Motion, Trajectory, Unreachable
from swarm.world import PoseEnu


class SimDriver:
    """Simulated rover (``ground=True``) or drone.

    Parameters
    ----------
    motion : sim.kinematics.Motion
    clock : MissionClock
    home_m : (3,) float
        Rover: start cell centre. Drone: hover point above its launch pad.
    battery : Battery or None
        Drones only.
    """

    def __init__(self, motion: Motion, clock: MissionClock, home_m, battery: Battery | None = None):
        self.motion, self.clock = motion, clock
        self.ground = motion.ground
        self.home_m = np.asarray(home_m, float)
        self.battery = battery
        start = self.home_m if self.ground else np.r_[self.home_m[:2], 0.0]
        self._static = (start, 0.0)
        self._traj: Trajectory | None = None
        self._t0 = 0.0
        self._odometer = 0.0
        self.airborne = False
        self._mark = 0.0

    follows_paths = True
    """go_to plans and follows its own A* path."""

    async def connect(self, background=None) -> None:
        return None

    def linked(self) -> bool:
        return True

    def hold(self) -> None:
        """Stop where it is (the simulation stops at once)."""
        here = self.pose()
        self._odometer = self.distance_m()
        self._static, self._traj = (np.array(here.pos_m), here.yaw_rad), None

    def pose(self) -> PoseEnu:
        if self._traj is None:
            pos, yaw = self._static
        else:
            pos, yaw = self._traj.at(self.clock.now_s() - self._t0)
        return PoseEnu(float(pos[0]), float(pos[1]), float(pos[2]), float(yaw))

    async def poses(self, rate_hz: float) -> AsyncIterator[PoseEnu]:
        while True:
            yield self.pose()
            await asyncio.sleep(1.0 / rate_hz)

    def _drain(self) -> None:
        now = self.clock.now_s()
        if self.battery is not None and self.airborne:
            self.battery.drain(now - self._mark)
        self._mark = now

    def battery_s(self) -> float | None:
        if self.battery is None:
            return None
        self._drain()
        return self.battery.remaining_s

    def distance_m(self) -> float:
        if self._traj is None:
            return self._odometer
        pos, _ = self._traj.at(self.clock.now_s() - self._t0)
        return self._odometer - float(np.linalg.norm(self._traj._end_m - pos))

    def _follow(self, traj: Trajectory) -> None:
        here = self.pose()
        if self._traj is not None:
            self._odometer = self.distance_m()
        self._static = (np.array(here.pos_m), here.yaw_rad)
        self._traj, self._t0 = traj, self.clock.now_s()
        self._odometer += traj.distance_m

    async def _run(self, traj: Trajectory, tolerance_m: float) -> None:
        self._follow(traj)
        await self.clock.sleep_until(self._t0 + traj.arrival_s(tolerance_m))

    async def arm_takeoff(self) -> None:
        if self.ground or self.airborne:
            return
        self._drain()
        self.airborne = True
        here = self.pose()
        traj = Trajectory(here.pos_m, here.yaw_rad, self.motion.speed,
                          None if self.motion.model == "thesis" else self.motion.accel)
        traj.move(self.home_m)
        await self._run(traj, 0.0)

    async def go_to(self, pos_m, face_m=None, tolerance_m: float = 1.0) -> None:
        if not self.ground and not self.airborne:
            raise DriverError("go_to: the drone is on the ground; arm_takeoff first")
        here = self.pose()
        try:
            traj = self.motion.leg(np.array(here.pos_m), np.asarray(pos_m, float), here.yaw_rad,
                                   face_m=None if face_m is None else np.asarray(face_m, float))
        except Unreachable as exc:
            raise DriverError(f"go_to: {exc}") from None
        await self._run(traj, tolerance_m)

    async def return_home(self) -> None:
        await self.go_to(self.home_m, tolerance_m=0.0)

    async def land(self) -> None:
        if self.ground or not self.airborne:
            return
        here = self.pose()
        traj = Trajectory(here.pos_m, here.yaw_rad, self.motion.speed,
                          None if self.motion.model == "thesis" else self.motion.accel)
        traj.move([here.x_m, here.y_m, 0.0])
        await self._run(traj, 0.0)
        self._drain()
        self.airborne = False

    async def swap_battery(self) -> None:
        """On the pad: wait the swap time, then the battery is full."""
        if self.airborne:
            raise DriverError("swap_battery: land first")
        await self.clock.sleep(self.battery.swap_s)
        self.battery.swap()

    async def close(self) -> None:
        return None
