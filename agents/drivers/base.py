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


def split_link(link: str, kinds: tuple[str, ...], default_baud: int,
               default_host: str | None = None) -> tuple[str, str, int] | None:
    """``(kind, host, port)`` from ``KIND:HOST:PORT`` (``kind`` a network one of ``kinds``),
    or ``("serial", device, baud)`` from ``serial:DEVICE[:BAUD]``; None if ``link`` is not
    one of these. An empty host is ``default_host`` (None: not allowed)."""
    kind, _, rest = link.partition(":")
    try:
        if kind in kinds and kind != "serial":
            host, _, port = rest.rpartition(":")
            host = host or default_host
            if host and 0 < int(port) < 65536:
                return kind, host, int(port)
        elif kind == "serial" and kind in kinds and rest:
            device, _, baud = rest.partition(":")
            return "serial", device, int(baud) if baud else default_baud
    except ValueError:
        pass
    return None
