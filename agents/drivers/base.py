"""The driver interface every vehicle agent talks to (modelled on MAVSDK-Python's).

Commands are awaited and raise :class:`DriverError` with a reason; poses are an async
stream. Positions are in the mission frame (ENU metres); a driver converts at its own edge
(MAVLink: NED).
"""

from __future__ import annotations

from typing import AsyncIterator, Protocol

from swarm.background import Background
from swarm.world import PoseEnu


class DriverError(RuntimeError):
    """A driver command failed; the message says which and why."""


class Driver(Protocol):
    async def connect(self, background: Background | None = None) -> None:
        """Reach the vehicle (or its simulation); the driver's own loops, if any, run in
        ``background`` (the agent's: their crash ends the agent)."""

    async def arm_takeoff(self) -> None:
        """Arm; a drone also climbs to its lowest mission layer above its launch pad."""

    async def go_to(self, pos_m, face_m=None, tolerance_m: float = 1.0) -> None:
        """Move to ``pos_m``; return once within ``tolerance_m`` (a drone also faces ``face_m``)."""

    def pose(self) -> PoseEnu:
        """The latest pose."""

    def poses(self, rate_hz: float) -> AsyncIterator[PoseEnu]:
        """Poses as an async stream at ``rate_hz`` (wall clock)."""

    def battery_s(self) -> float | None:
        """Remaining flight time in seconds (None for a rover)."""

    def distance_m(self) -> float:
        """Odometer."""

    def linked(self) -> bool:
        """Whether the vehicle is reachable now (a MAVLink driver: HEARTBEATs are arriving)."""

    def hold(self) -> None:
        """Stop and hold the current position (no further motion toward the last goal)."""

    async def return_home(self) -> None:
        """Go back to the launch point (a drone: the hover point above its pad)."""

    async def land(self) -> None:
        """A drone lands on its pad (a rover: no-op)."""

    async def close(self) -> None:
        """Release the connection."""
