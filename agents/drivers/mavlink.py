"""The MAVLink driver: PX4 (OFFBOARD) or ArduPilot (GUIDED) over UDP or serial, asyncio, pymavlink.

Links: ``udp:HOST:PORT`` listens on HOST:PORT and answers whoever sends (PX4 SITL and the
emulator send to 14540+i; a companion computer's mavlink-router or PX4's own UDP link the
same way); ``serial:DEVICE[:BAUD]`` opens a UART or USB port (pyserial, the ``onboard``
extra; default 921600 baud, PX4's TELEM2 default for companions).

Frames: the mission frame is ENU about the map's south-west corner; the autopilot's local
frame is NED about its home. ``home_enu_m`` (the vehicle's launch point in the mission frame,
ground level) converts at this edge only: north = y - y0, east = x - x0, down = -(z - z0).

PX4 (offboard control as PX4's source defines it): the companion sends its own HEARTBEAT at 1 Hz; a position setpoint
stream (SET_POSITION_TARGET_LOCAL_NED, frame LOCAL_NED, type mask 2552: position and yaw) runs at
``stream_hz`` (>= 10) from before the switch to OFFBOARD (DO_SET_MODE, param1 = 1,
param2 = 6) until the driver closes; a mode change counts only once HEARTBEAT shows it, and
a refused switch is retried with exponential backoff. Every command has a timeout and fails
with :class:`MavlinkError` naming the command and the result.
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
import time
from typing import AsyncIterator

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from agents.drivers.base import DriverError  # noqa: E402
from swarm.links import split_link  # noqa: E402
from swarm.autopilot_modes import ARDUPILOT_GUIDED, MAIN_OFFBOARD, POSITION_YAW_MASK, px4_custom_mode  # noqa: E402
from swarm.background import Background  # noqa: E402
from swarm.errors import InputError, require  # noqa: E402
from swarm.world import PoseEnu  # noqa: E402


class MavlinkError(DriverError):
    """A MAVLink command failed or timed out."""


def parse_link(link) -> tuple[str, str, int]:
    """``("udp", host, port)`` or ``("serial", device, baud)`` from a port number or a link
    string ``udp:HOST:PORT`` / ``serial:DEVICE[:BAUD]``."""
    if isinstance(link, int):
        return "udp", "127.0.0.1", link
    parsed = split_link(str(link), ("udp", "serial"), 921600)
    if parsed is not None:
        return parsed
    raise InputError(f"MAVLink link {link!r}: expected udp:HOST:PORT (e.g. udp:127.0.0.1:14540) or "
                     f"serial:DEVICE[:BAUD] (e.g. serial:/dev/ttyAMA0:921600)")


class MavlinkDriver(asyncio.DatagramProtocol):
    """One vehicle over UDP (listens, answers the peer) or a serial port.

    Parameters
    ----------
    link : int or str
        A UDP port on ``host`` (PX4 SITL: 14540+i), or ``udp:HOST:PORT`` / ``serial:DEVICE[:BAUD]``.
    home_enu_m : (x, y, z)
        The vehicle's launch point in the mission frame (ground), metres: the origin of its
        local NED frame. ``home_m`` is then, as for the simulated driver, the hover point
        ``hover_m`` above it for a drone.
    hover_m : float
        Drone: take-off height above home (the mission's lowest layer).
    ground : bool
        Rover flavour (no take-off; z fixed at the ground).
    flight_time_s : float
        Full battery in seconds, to turn the reported percentage into seconds.
    link_timeout_s : float
        Without an autopilot HEARTBEAT for this long (wall s), :meth:`linked` is False.
    swap_timeout_s : float
        How long (wall s) :meth:`swap_battery` waits for a fresh battery.
    """

    def __init__(self, link, home_enu_m, hover_m: float = 1.5, ground: bool = False,
                 host: str = "127.0.0.1", stream_hz: float = 20.0, timeout_s: float = 5.0,
                 flight_time_s: float = 1080.0, link_timeout_s: float = 3.0, swap_timeout_s: float = 900.0):
        self.kind, a, b = parse_link(link if not isinstance(link, int) else f"udp:{host}:{link}")
        self.host, self.port = (a, b) if self.kind == "udp" else (None, None)
        self.device, self.baud = (a, b) if self.kind == "serial" else (None, None)
        self.where = f"udp {a}:{b}" if self.kind == "udp" else f"serial {a} at {b} baud"
        self._serial = None
        self.origin_m = tuple(float(c) for c in home_enu_m)
        self.hover_m, self.ground = hover_m, ground
        x0, y0, z0 = self.origin_m
        # as for the simulated driver: a drone's home is the hover point above its pad
        self.home_m = self.origin_m if ground else (x0, y0, z0 + hover_m)
        self.stream_hz, self.timeout_s = stream_hz, timeout_s
        self.flight_time_s = flight_time_s
        self.link_timeout_s = link_timeout_s
        self.swap_timeout_s = swap_timeout_s
        self.heartbeat_at = -math.inf
        self.mav = mavlink.MAVLink(self, srcSystem=245, srcComponent=191)
        self.transport = None
        self.peer = None
        self.target_system, self.target_component = 1, 1
        self.autopilot = None
        self.heartbeat = None
        self.ned = None  # (x, y, z) of the latest LOCAL_POSITION_NED
        self.battery_pct = None
        self.battery_left_s = None  # BATTERY_STATUS.time_remaining, when the autopilot estimates it
        self.setpoint = None  # NED
        self.yaw = 0.0
        self.stream_sent = 0
        self._acks: dict[int, asyncio.Future] = {}
        self._tasks: list[asyncio.Task] = []
        self._heard = asyncio.Event()
        self._news = asyncio.Event()
        """Set on every datagram from the autopilot: waits re-check their condition."""
        self._odometer = 0.0
        self._last = None
        self.airborne = False

    # -- transport --------------------------------------------------------------------
    def write(self, buf: bytes) -> None:
        if self._serial is not None:
            try:
                self._serial.write(buf)
            except Exception:  # unplugged: the missing HEARTBEATs report the link lost
                pass
        elif self.transport is not None and self.peer is not None:
            self.transport.sendto(buf, self.peer)

    def _on_serial(self) -> None:
        try:
            data = self._serial.read(4096)
        except Exception:
            return
        if data:
            self.datagram_received(data, None)

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        self.peer = addr
        self._news.set()
        try:
            msgs = self.mav.parse_buffer(data) or []
        except mavlink.MAVError:
            return
        for m in msgs:
            kind = m.get_type()
            if kind == "HEARTBEAT" and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                self.heartbeat, self.heartbeat_at = m, time.monotonic()
                self.target_system, self.target_component = m.get_srcSystem(), m.get_srcComponent()
                self.autopilot = "px4" if m.autopilot == mavlink.MAV_AUTOPILOT_PX4 else "ardupilot"
                self.vehicle = "rover" if m.type == mavlink.MAV_TYPE_GROUND_ROVER else "quad"
                self._heard.set()
            elif kind == "LOCAL_POSITION_NED":
                p = (m.x, m.y, m.z)
                if self._last is not None:
                    self._odometer += math.dist(p, self._last)
                self._last = self.ned = p
            elif kind == "SYS_STATUS" and m.battery_remaining >= 0:
                self.battery_pct = m.battery_remaining
            elif kind == "BATTERY_STATUS" and m.id == 0:
                self.battery_left_s = m.time_remaining if m.time_remaining > 0 else None
            elif kind == "COMMAND_ACK":
                fut = self._acks.pop(m.command, None)
                if fut is not None and not fut.done():
                    fut.set_result(m.result)

    # -- frames -----------------------------------------------------------------------
    def to_ned(self, pos_m) -> tuple[float, float, float]:
        x0, y0, z0 = self.origin_m
        return (pos_m[1] - y0, pos_m[0] - x0, 0.0 if self.ground else -(pos_m[2] - z0))

    def to_enu(self, ned) -> tuple[float, float, float]:
        x0, y0, z0 = self.origin_m
        return (ned[1] + x0, ned[0] + y0, -ned[2] + z0)

    # -- interface --------------------------------------------------------------------
    async def connect(self, background: Background | None = None) -> None:
        """Open the link and wait for the autopilot. The heartbeats and the setpoint stream
        run in ``background`` (default the driver's own): a crash is logged, not silent."""
        loop = asyncio.get_running_loop()
        background = background or Background(logging.getLogger(__name__))
        if self.kind == "serial":
            serial = require("serial", "onboard")
            try:
                self._serial = serial.Serial(self.device, self.baud, timeout=0)
            except (serial.SerialException, OSError) as exc:
                raise MavlinkError(f"connect: cannot open {self.where} ({exc})") from None
            loop.add_reader(self._serial.fileno(), self._on_serial)
        else:
            try:
                await loop.create_datagram_endpoint(lambda: self, local_addr=(self.host, self.port))
            except OSError as exc:
                raise MavlinkError(f"connect: cannot listen on {self.where} ({exc.strerror})") from None
        self._tasks.append(background.start(self._heartbeats(), f"MAVLink heartbeats on {self.where}"))
        try:
            await asyncio.wait_for(self._heard.wait(), self.timeout_s)
        except asyncio.TimeoutError:
            raise MavlinkError(f"connect: no autopilot HEARTBEAT on {self.where} within "
                               f"{self.timeout_s:.0f} s") from None
        for _ in range(int(self.timeout_s / 0.05)):  # a pose before anything else
            if self.ned is not None:
                break
            await asyncio.sleep(0.05)
        self.setpoint = self.ned
        self._tasks.append(background.start(self._stream(), f"MAVLink setpoint stream on {self.where}"))

    async def _heartbeats(self) -> None:
        while True:
            self.mav.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                                    mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE))
            await asyncio.sleep(1.0)

    async def _stream(self) -> None:
        """The offboard setpoint stream, at stream_hz, from connect until close."""
        period = 1.0 / self.stream_hz
        next_t = time.monotonic()
        while True:
            if self.setpoint is not None:
                x, y, z = self.setpoint
                self.mav.send(self.mav.set_position_target_local_ned_encode(
                    0, self.target_system, self.target_component, mavlink.MAV_FRAME_LOCAL_NED, POSITION_YAW_MASK,
                    x, y, z, 0, 0, 0, 0, 0, 0, self.yaw, 0))
                self.stream_sent += 1
            next_t += period
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))

    async def command(self, cmd: int, *params: float) -> None:
        """COMMAND_LONG and its ACK; raises MavlinkError unless ACCEPTED."""
        p = list(params) + [0.0] * (7 - len(params))
        fut = asyncio.get_running_loop().create_future()
        self._acks[cmd] = fut
        self.mav.send(self.mav.command_long_encode(self.target_system, self.target_component, cmd, 0, *p))
        try:
            result = await asyncio.wait_for(fut, self.timeout_s)
        except asyncio.TimeoutError:
            raise MavlinkError(f"command {cmd}: no COMMAND_ACK within {self.timeout_s:.0f} s") from None
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise MavlinkError(f"command {cmd}: refused with MAV_RESULT {result}")

    async def _until(self, pred, what: str, timeout_s: float) -> None:
        """Until ``pred()`` holds, checked on every message from the autopilot."""
        deadline = time.monotonic() + timeout_s
        while not pred():
            left = deadline - time.monotonic()
            if left <= 0:
                raise MavlinkError(f"{what}: not confirmed within {timeout_s:.0f} s")
            self._news.clear()
            try:
                await asyncio.wait_for(self._news.wait(), min(left, 0.1))
            except asyncio.TimeoutError:
                pass

    def _armed(self) -> bool:
        return bool(self.heartbeat and self.heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def _offboard(self) -> tuple[tuple, int]:
        """DO_SET_MODE arguments and the HEARTBEAT custom_mode of OFFBOARD (PX4) / GUIDED."""
        if self.autopilot == "px4":
            return (1, MAIN_OFFBOARD), px4_custom_mode(MAIN_OFFBOARD)
        mode = ARDUPILOT_GUIDED[self.vehicle]
        return (1, mode), mode

    async def set_mode_offboard(self, retries: int = 4) -> None:
        """OFFBOARD (PX4) or GUIDED (ArduPilot), retried with backoff, confirmed by HEARTBEAT."""
        args, want = self._offboard()
        delay = 0.2
        for attempt in range(retries + 1):
            try:
                await self.command(mavlink.MAV_CMD_DO_SET_MODE, *args)
                await self._until(lambda: self.heartbeat.custom_mode == want, "mode switch", 3.0)
                return
            except MavlinkError as exc:
                if attempt == retries:
                    raise MavlinkError(f"mode switch to offboard refused {retries + 1} times: {exc}") from None
                await asyncio.sleep(delay)
                delay *= 2

    async def arm_takeoff(self) -> None:
        """Arm, enter OFFBOARD (GUIDED) and, for a drone on the ground, climb to ``hover_m``.

        PX4: arm, then OFFBOARD with the stream already at the hover point (the climb is a
        setpoint). ArduPilot (from its Copter guided-mode docs; not run against ArduPilot
        here): GUIDED first, arm, then MAV_CMD_NAV_TAKEOFF. Also brings a vehicle back under
        control after a failsafe (Hold, RTL, landed)."""
        in_offboard = self.heartbeat is not None and self.heartbeat.custom_mode == self._offboard()[1]
        if self._armed() and (self.ground or self.airborne) and in_offboard:
            return
        ardupilot = self.autopilot == "ardupilot"
        if not self._armed():
            self.airborne = False
        climb = not self.ground and not self.airborne
        self.setpoint = (self.ned[0], self.ned[1], -self.hover_m) if climb else self.ned
        if ardupilot and not in_offboard:
            await self.set_mode_offboard()
        if not self._armed():
            await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            await self._until(self._armed, "arm", 3.0)
        if not ardupilot:
            await self.set_mode_offboard()
        if climb:
            if ardupilot:
                await self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, self.hover_m)
            await self._until(lambda: abs(self.ned[2] + self.hover_m) < 0.3, "take-off", 60.0)
            self.airborne = True

    async def go_to(self, pos_m, face_m=None, tolerance_m: float = 1.0) -> None:
        target = self.to_ned(pos_m)
        if face_m is not None:
            dx, dy = face_m[0] - pos_m[0], face_m[1] - pos_m[1]
            if math.hypot(dx, dy) > 1e-6:
                self.yaw = math.pi / 2 - math.atan2(dy, dx)  # ENU heading -> NED yaw
        self.setpoint = target
        await self._until(lambda: math.dist(self.ned, target) <= max(tolerance_m, 0.05), "go_to", 600.0)

    def pose(self) -> PoseEnu:
        x, y, z = self.to_enu(self.ned)
        return PoseEnu(x, y, z, math.pi / 2 - self.yaw)

    async def poses(self, rate_hz: float) -> AsyncIterator[PoseEnu]:
        while True:
            yield self.pose()
            await asyncio.sleep(1.0 / rate_hz)

    def battery_s(self) -> float | None:
        """The autopilot's remaining-time estimate, else the percentage of ``flight_time_s``."""
        if self.ground or self.battery_pct is None:
            return None
        if self.battery_left_s is not None:
            return float(self.battery_left_s)
        return self.flight_time_s * self.battery_pct / 100.0

    def distance_m(self) -> float:
        return self._odometer

    def linked(self) -> bool:
        return time.monotonic() - self.heartbeat_at <= self.link_timeout_s

    def hold(self) -> None:
        """Hold at the latest known position (the setpoint stream goes on there)."""
        if self.ned is not None:
            self.setpoint = self.ned

    async def return_home(self) -> None:
        await self.go_to(self.home_m, tolerance_m=0.3)

    async def land(self) -> None:
        if self.ground:
            return
        await self.command(mavlink.MAV_CMD_NAV_LAND)
        await self._until(lambda: not self._armed(), "land", 60.0)
        self.airborne = False

    follows_paths = False
    """The autopilot flies straight to a setpoint: the agent feeds it the path's waypoints."""

    async def swap_battery(self, full_pct: float = 95.0) -> None:
        """Wait on the pad until the autopilot reports a fresh battery (>= ``full_pct``).

        Someone has to swap it: the operator on a real vehicle (a swap that reboots the
        autopilot shows as a link loss and return), the emulator's ground crew in tests."""
        if self.airborne:
            raise MavlinkError("swap_battery: land first")
        await self._until(lambda: (self.battery_pct or 0) >= full_pct, "battery swap", self.swap_timeout_s)

    async def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        if self.transport is not None:
            self.transport.close()
            self.transport = None
        if self._serial is not None:
            asyncio.get_running_loop().remove_reader(self._serial.fileno())
            self._serial.close()
            self._serial = None
