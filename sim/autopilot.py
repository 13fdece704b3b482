"""A MAVLink autopilot emulator that behaves on the wire as PX4 does (a simulation).

Scope so far (issue 4, first part): PX4's ports (bind 14580+i, send to 14540+i), HEARTBEAT
with PX4 custom modes (boots in AUTO.LOITER, "Hold"), arming and disarming with PX4's rules
(auto-disarm ``auto_disarm_s`` after arming without take-off), DO_SET_MODE refused with
TEMPORARILY_REJECTED without an offboard setpoint stream, OFFBOARD position control from
SET_POSITION_TARGET_LOCAL_NED, failsafe to Hold or RTL when the stream is lost for
``offboard_loss_s``, take-off, land and return-to-launch, and LOCAL_POSITION_NED,
GLOBAL_POSITION_INT, HOME_POSITION, SYS_STATUS, EXTENDED_SYS_STATE telemetry. Motion: a point mass with speed and
acceleration limits, integrated at 50 Hz in real time. Frame: local NED (m) about home.

Facts from PX4's source as DESIGN.md §6 records them: custom_mode = main << 16 | sub << 24;
OFFBOARD main mode 6; AUTO main mode 4 with sub modes TAKEOFF 2, LOITER 3, RTL 5, LAND 6.
"""

from __future__ import annotations

import asyncio
import math
import os
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

MAIN_AUTO, MAIN_OFFBOARD = 4, 6
SUB_TAKEOFF, SUB_LOITER, SUB_RTL, SUB_LAND = 2, 3, 5, 6
POSITION_MASKS = (3576, 2552)
"""SET_POSITION_TARGET_LOCAL_NED type masks PX4 takes as position (+ yaw) setpoints."""
TICK_S = 0.02
HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_M = 48.0833, 11.2833, 590.0
"""Where the emulated home is on the globe (flat-earth around it), for GLOBAL_POSITION_INT."""
_M_PER_DEG_LAT = 111_320.0


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT custom_mode for a main and sub mode."""
    return (main << 16) | (sub << 24)


def px4_mode_of(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


class _Writer:
    """File-like sink for pymavlink's ``mav.send`` (which advances the sequence number)."""

    def __init__(self, emulator):
        self.emulator = emulator

    def write(self, buf: bytes) -> None:
        if self.emulator.transport is not None:
            self.emulator.transport.sendto(buf, self.emulator.remote)


class Px4Emulator(asyncio.DatagramProtocol):
    """One emulated PX4 vehicle, instance ``instance``.

    Parameters
    ----------
    instance : int
        Binds UDP 14580+instance and sends to 14540+instance on ``host``.
    vehicle : {"quad", "rover"}
    failsafe : {"hold", "rtl"}
        What offboard loss falls back to.
    speed_mps, accel_mps2 : float
        Horizontal and vertical limits of the point-mass model.
    speedup : float
        Vehicle motion runs this many times faster than real time (as PX4 SITL's speed
        factor); the safety timers (auto-disarm, offboard loss) stay in real time.
    """

    def __init__(self, instance: int = 0, vehicle: str = "quad", failsafe: str = "hold",
                 speed_mps: float = 2.0, accel_mps2: float = 1.0, host: str = "127.0.0.1",
                 auto_disarm_s: float = 10.0, offboard_loss_s: float = 1.0,
                 takeoff_alt_m: float = 2.5, rtl_alt_m: float = 5.0, speedup: float = 1.0):
        if vehicle not in ("quad", "rover"):
            raise ValueError(f"vehicle {vehicle!r}, expected quad or rover")
        if not 0 <= instance <= 254:
            raise ValueError(f"instance {instance}: expected 0 .. 254 (system id 1 + instance is one byte)")
        self.instance, self.vehicle, self.failsafe = instance, vehicle, failsafe
        self.speed, self.accel = speed_mps, accel_mps2
        self.host = host
        self.local = (host, 14580 + instance)
        self.remote = (host, 14540 + instance)
        self.auto_disarm_s, self.offboard_loss_s = auto_disarm_s, offboard_loss_s
        self.takeoff_alt, self.rtl_alt = takeoff_alt_m, rtl_alt_m
        self.speedup = speedup
        self.mav = mavlink.MAVLink(_Writer(self), srcSystem=1 + instance, srcComponent=1)
        self.transport = None
        self.t0 = time.monotonic()
        self.mode = (MAIN_AUTO, SUB_LOITER)  # PX4 boots in Hold
        self.armed = False
        self.armed_at = 0.0
        self.took_off = False
        self.pos = [0.0, 0.0, 0.0]  # NED, m
        self.vel = [0.0, 0.0, 0.0]
        self.yaw = 0.0
        self.hold = [0.0, 0.0, 0.0]
        self.setpoint = None
        self.setpoint_at = -math.inf
        self.rtl_stage = 0
        self._tasks: list[asyncio.Task] = []
        self.commands: list[tuple[int, int]] = []
        """(command, result) of every COMMAND_LONG answered, for inspection."""

    # -- lifecycle --------------------------------------------------------------------
    async def start(self) -> "Px4Emulator":
        loop = asyncio.get_running_loop()
        await loop.create_datagram_endpoint(lambda: self, local_addr=self.local)
        self._tasks = [asyncio.create_task(self._physics()), asyncio.create_task(self._telemetry())]
        return self

    async def stop(self) -> None:
        for t in self._tasks:
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        if self.transport is not None:
            self.transport.close()
            self.transport = None

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        try:
            msgs = self.mav.parse_buffer(data) or []
        except mavlink.MAVError:
            return
        for msg in msgs:
            self._handle(msg)

    # -- state ------------------------------------------------------------------------
    def now(self) -> float:
        return time.monotonic() - self.t0

    @property
    def landed(self) -> bool:
        return self.vehicle == "rover" or self.pos[2] > -0.05

    def _set_mode(self, main: int, sub: int = 0) -> None:
        self.mode = (main, sub)
        if self.mode == (MAIN_AUTO, SUB_LOITER):
            self.hold = list(self.pos)
        if self.mode == (MAIN_AUTO, SUB_RTL):
            self.rtl_stage = 0

    def _stream_alive(self) -> bool:
        return self.now() - self.setpoint_at <= self.offboard_loss_s

    # -- messages ---------------------------------------------------------------------
    def _handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            if msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED and msg.type_mask in POSITION_MASKS:
                self.setpoint = [msg.x, msg.y, msg.z, msg.yaw if msg.type_mask == 2552 else None]
                self.setpoint_at = self.now()
        elif kind == "COMMAND_LONG":
            result = self._command(msg)
            self.commands.append((msg.command, result))
            self.mav.send(self.mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                      msg.get_srcComponent()))

    def _command(self, c) -> int:
        m = mavlink
        if c.command == m.MAV_CMD_COMPONENT_ARM_DISARM:
            if c.param1 >= 0.5:
                if not self.armed:
                    self.armed, self.armed_at, self.took_off = True, self.now(), False
                return m.MAV_RESULT_ACCEPTED
            if not self.landed and int(c.param2) != 21196:  # PX4 refuses in-air disarm unless forced
                return m.MAV_RESULT_DENIED
            self.armed = False
            return m.MAV_RESULT_ACCEPTED
        if c.command == m.MAV_CMD_DO_SET_MODE:
            if not int(c.param1) & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return m.MAV_RESULT_UNSUPPORTED
            main, sub = int(c.param2), int(c.param3)
            if main == MAIN_OFFBOARD and not self._stream_alive():
                return m.MAV_RESULT_TEMPORARILY_REJECTED
            if main not in (MAIN_AUTO, MAIN_OFFBOARD):
                return m.MAV_RESULT_UNSUPPORTED
            self._set_mode(main, sub if main == MAIN_AUTO else 0)
            return m.MAV_RESULT_ACCEPTED
        if c.command == m.MAV_CMD_NAV_TAKEOFF:
            if not self.armed or self.vehicle == "rover":
                return m.MAV_RESULT_DENIED
            if not math.isnan(c.param7) and c.param7 > 0:
                self.takeoff_alt = c.param7
            self._set_mode(MAIN_AUTO, SUB_TAKEOFF)
            return m.MAV_RESULT_ACCEPTED
        if c.command == m.MAV_CMD_NAV_LAND:
            self._set_mode(MAIN_AUTO, SUB_LAND)
            return m.MAV_RESULT_ACCEPTED
        if c.command == m.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._set_mode(MAIN_AUTO, SUB_RTL)
            return m.MAV_RESULT_ACCEPTED
        if c.command in (m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAV_CMD_REQUEST_MESSAGE):
            return m.MAV_RESULT_ACCEPTED
        return m.MAV_RESULT_UNSUPPORTED

    # -- behaviour --------------------------------------------------------------------
    def _target(self):
        main, sub = self.mode
        if not self.armed:
            return None
        if main == MAIN_OFFBOARD:
            if not self._stream_alive():
                self._set_mode(MAIN_AUTO, SUB_RTL if self.failsafe == "rtl" else SUB_LOITER)
                return self._target()
            x, y, z, yaw = self.setpoint
            if yaw is not None:
                self.yaw = yaw
            return [x, y, 0.0 if self.vehicle == "rover" else z]
        if sub == SUB_TAKEOFF:
            if self.pos[2] <= -self.takeoff_alt + 0.1:
                self.took_off = True
                self._set_mode(MAIN_AUTO, SUB_LOITER)
            return [self.pos[0], self.pos[1], -self.takeoff_alt]
        if sub == SUB_LAND:
            return [self.pos[0], self.pos[1], 0.0]
        if sub == SUB_RTL:
            if self.vehicle == "rover":
                return [0.0, 0.0, 0.0]
            if self.rtl_stage == 0 and self.pos[2] > -self.rtl_alt + 0.2:
                return [self.pos[0], self.pos[1], -self.rtl_alt]
            self.rtl_stage = max(self.rtl_stage, 1)
            if math.hypot(self.pos[0], self.pos[1]) > 0.3:
                return [0.0, 0.0, -self.rtl_alt]
            return [0.0, 0.0, 0.0]
        return list(self.hold)

    async def _physics(self) -> None:
        while True:
            await asyncio.sleep(TICK_S)
            target = self._target()
            if target is not None:
                n = max(1, math.ceil(self.speedup))
                for _ in range(n):  # sub-steps of at most TICK_S mission seconds
                    self._step(target, TICK_S * self.speedup / n)
                if not self.landed:
                    self.took_off = True
            if self.armed and self.landed and self.vehicle == "quad":
                if self.took_off and self.mode[1] in (SUB_LAND, SUB_RTL):
                    self.armed = False  # PX4 disarms after landing
                elif not self.took_off and self.now() - self.armed_at > self.auto_disarm_s:
                    self.armed = False  # COM_DISARM_PRFLT: no take-off within 10 s

    def _step(self, target, dt) -> None:
        for i in range(3):
            err = target[i] - self.pos[i]
            # speed that can still stop at the target, limited by speed and acceleration
            v_want = math.copysign(min(self.speed, math.sqrt(2 * self.accel * abs(err))), err)
            dv = max(-self.accel * dt, min(self.accel * dt, v_want - self.vel[i]))
            self.vel[i] += dv
            self.pos[i] += self.vel[i] * dt
        if self.pos[2] > 0:
            self.pos[2], self.vel[2] = 0.0, 0.0

    # -- telemetry --------------------------------------------------------------------
    def heartbeat(self) -> None:
        m = mavlink
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        kind = m.MAV_TYPE_QUADROTOR if self.vehicle == "quad" else m.MAV_TYPE_GROUND_ROVER
        status = m.MAV_STATE_ACTIVE if self.armed else m.MAV_STATE_STANDBY
        self.mav.send(self.mav.heartbeat_encode(kind, m.MAV_AUTOPILOT_PX4, base,
                                                px4_custom_mode(*self.mode), status))

    async def _telemetry(self) -> None:
        m = mavlink
        k = 0
        while True:
            t_ms = int(self.now() * 1000) & 0xFFFFFFFF
            if k % 30 == 0:  # 1 Hz
                self.heartbeat()
                sensors = (m.MAV_SYS_STATUS_SENSOR_3D_GYRO | m.MAV_SYS_STATUS_SENSOR_3D_ACCEL |
                           m.MAV_SYS_STATUS_SENSOR_3D_MAG | m.MAV_SYS_STATUS_SENSOR_GPS |
                           m.MAV_SYS_STATUS_PREARM_CHECK)
                self.mav.send(self.mav.sys_status_encode(sensors, sensors, sensors, 100, 16000, 500, 80,
                                                         0, 0, 0, 0, 0, 0))
                self.mav.send(self.mav.home_position_encode(
                    int(HOME_LAT_DEG * 1e7), int(HOME_LON_DEG * 1e7), int(HOME_ALT_M * 1000),
                    0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0))
            if k % 6 == 0:  # 5 Hz
                landed = m.MAV_LANDED_STATE_ON_GROUND if self.landed else m.MAV_LANDED_STATE_IN_AIR
                self.mav.send(self.mav.extended_sys_state_encode(0, landed))
            self.mav.send(self.mav.local_position_ned_encode(t_ms, *self.pos, *self.vel))  # 30 Hz
            lat = HOME_LAT_DEG + self.pos[0] / _M_PER_DEG_LAT
            lon = HOME_LON_DEG + self.pos[1] / (_M_PER_DEG_LAT * math.cos(math.radians(HOME_LAT_DEG)))
            hdg = int(math.degrees(self.yaw) % 360 * 100)
            self.mav.send(self.mav.global_position_int_encode(
                t_ms, int(lat * 1e7), int(lon * 1e7), int((HOME_ALT_M - self.pos[2]) * 1000),
                int(-self.pos[2] * 1000), *(int(v * 100) for v in self.vel), hdg))
            k += 1
            await asyncio.sleep(1 / 30)
