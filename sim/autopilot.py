"""A MAVLink autopilot emulator that behaves on the wire as PX4 does (a simulation).

What it covers: PX4's ports (bind 14580+i, send to 14540+i), HEARTBEAT
with PX4 custom modes (boots in AUTO.LOITER, "Hold"), arming and disarming with PX4's rules
(auto-disarm ``auto_disarm_s`` after arming without take-off), DO_SET_MODE refused with
TEMPORARILY_REJECTED without an offboard setpoint stream, OFFBOARD position control from
SET_POSITION_TARGET_LOCAL_NED, failsafe to Hold or RTL when the stream is lost for
``offboard_loss_s``, take-off, land and return-to-launch, and LOCAL_POSITION_NED,
GLOBAL_POSITION_INT, HOME_POSITION, SYS_STATUS, BATTERY_STATUS, EXTENDED_SYS_STATE
telemetry. Frame: local NED (m) about home.

Motion and battery come from ``sim.kinematics``, as for the simulated driver: each new
target (setpoint, take-off, land, RTL stage, hold point) starts a rest-to-rest
:class:`~sim.kinematics.Trajectory` from where the vehicle is (trapezoidal speed profile;
a rover first turns on the spot to face the target; a multicopter yaws to the setpoint's
yaw while it flies), and a :class:`~sim.kinematics.Battery` drains while airborne. PX4's
default battery failsafes act on it: RTL at 7 % (BAT_CRIT_THR), land at 5 %
(BAT_EMERGEN_THR). Optionally a ground crew swaps the battery of a landed, disarmed drone
after ``swap_s``.

Every landing or disarm ends a sortie: the next arm starts from a clean state (no
trajectory, no RTL stage, hold where the vehicle stands), so a drone flies again after a
battery swap. A crash of the emulator's tasks or message handling is logged with its
traceback and ends :meth:`Px4Emulator.until` with :class:`~swarm.background.TaskCrashed`
(the ``swarm autopilot`` process exits non-zero): a half-dead emulator that still sends
telemetry and ACKs but no longer moves is worse than none.

Fault injection, for tests and drills: ``reject_offboard`` refuses that many OFFBOARD
switches (TEMPORARILY_REJECTED, as PX4 answers while a pre-flight check fails);
``fail_after_s`` makes the physics task raise after that many vehicle seconds.

PX4's mode numbers and setpoint masks come from ``swarm.autopilot_modes``, the leaf module
the real driver (``agents.drivers.mavlink``) imports too.
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
import time

from sim.kinematics import Battery, Trajectory
from swarm.autopilot_modes import (MAIN_AUTO, MAIN_OFFBOARD, POSITION_MASKS, SUB_LAND, SUB_LOITER, SUB_RTL,
                                   SUB_TAKEOFF, px4_custom_mode)
from swarm.background import Background

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

TICK_S = 0.02
HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_M = 48.0833, 11.2833, 590.0
"""Where the emulated home is on the globe (flat-earth around it), for GLOBAL_POSITION_INT."""
_M_PER_DEG_LAT = 111_320.0
BAT_CRIT_PCT, BAT_EMERGEN_PCT = 7.0, 5.0
"""PX4's default critical (RTL) and emergency (land) battery thresholds, percent."""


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
    reject_offboard : int
        Fault injection: refuse this many OFFBOARD switches.
    fail_after_s : float or None
        Fault injection: the physics task raises after this many vehicle seconds.
    """

    def __init__(self, instance: int = 0, vehicle: str = "quad", failsafe: str = "hold",
                 speed_mps: float = 2.0, accel_mps2: float = 1.0, turn_rate_dps: float = 60.0,
                 host: str = "127.0.0.1", auto_disarm_s: float = 10.0, offboard_loss_s: float = 1.0,
                 takeoff_alt_m: float = 2.5, rtl_alt_m: float = 5.0, speedup: float = 1.0,
                 home_enu_m=(0.0, 0.0), flight_time_s: float | None = 1080.0,
                 swap_s: float | None = None, reject_offboard: int = 0, fail_after_s: float | None = None):
        if vehicle not in ("quad", "rover"):
            raise ValueError(f"vehicle {vehicle!r}, expected quad or rover")
        if not 0 <= instance <= 254:
            raise ValueError(f"instance {instance}: expected 0 .. 254 (system id 1 + instance is one byte)")
        self.instance, self.vehicle, self.failsafe = instance, vehicle, failsafe
        self.speed, self.accel, self.turn_rate = speed_mps, accel_mps2, math.radians(turn_rate_dps)
        self.host = host
        self.local = (host, 14580 + instance)
        self.remote = (host, 14540 + instance)
        self.auto_disarm_s, self.offboard_loss_s = auto_disarm_s, offboard_loss_s
        self.takeoff_alt, self.rtl_alt = takeoff_alt_m, rtl_alt_m
        self.speedup = speedup
        self.home_enu_m = (float(home_enu_m[0]), float(home_enu_m[1]))
        self.battery = Battery(flight_time_s if vehicle == "quad" else None, 0.0, swap_s or 0.0)
        self.swap_s = swap_s
        self.reject_offboard = reject_offboard
        self.fail_after_s = fail_after_s
        self.mav = mavlink.MAVLink(_Writer(self), srcSystem=1 + instance, srcComponent=1)
        self.transport = None
        self.t0 = time.monotonic()
        self.sim_s = 0.0
        """Vehicle time: advances ``speedup`` times faster than the wall clock."""
        self.mode = (MAIN_AUTO, SUB_LOITER)  # PX4 boots in Hold
        self.armed = False
        self.armed_at = 0.0
        self.took_off = False
        self.pos = [0.0, 0.0, 0.0]  # NED, m
        self.vel = [0.0, 0.0, 0.0]
        self.yaw = 0.0  # NED yaw: 0 = north, clockwise
        self.hold = [0.0, 0.0, 0.0]
        self.setpoint = None
        self.setpoint_at = -math.inf
        self.rtl_stage = 0
        self._leg: tuple | None = None
        """(goal, Trajectory, vehicle time of its start) of the current move: one value, so
        that a trajectory and the goal it leads to are only ever dropped together."""
        self._landed_at = None
        self.background = Background(logging.getLogger(f"{__name__}.{instance}"))
        self.commands: list[tuple[int, int]] = []
        """(command, result) of every COMMAND_LONG answered, for inspection."""

    # -- lifecycle --------------------------------------------------------------------
    async def start(self) -> "Px4Emulator":
        loop = asyncio.get_running_loop()
        await loop.create_datagram_endpoint(lambda: self, local_addr=self.local)
        self.background.start(self._physics(), f"PX4 emulator {self.instance} physics")
        self.background.start(self._telemetry(), f"PX4 emulator {self.instance} telemetry")
        return self

    async def until(self, *events) -> None:
        """Until one of ``events`` is set; raises TaskCrashed as soon as the emulator crashes."""
        await self.background.until(*events)

    async def stop(self) -> None:
        await self.background.cancel()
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
            try:
                self._handle(msg)
            except Exception as exc:  # a bug: go down loudly, not on as a vehicle that ignores a command
                self.background.fail(f"PX4 emulator {self.instance} handling {msg.get_type()}", exc)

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

    def _disarm(self) -> None:
        """End the sortie: nothing of it may steer the next one (arming starts afresh)."""
        self.armed, self.took_off = False, False
        self._leg = None
        self.rtl_stage = 0
        self.hold = list(self.pos)  # a re-armed vehicle holds where it stands
        self.vel = [0.0, 0.0, 0.0]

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
            self._disarm()
            return m.MAV_RESULT_ACCEPTED
        if c.command == m.MAV_CMD_DO_SET_MODE:
            if not int(c.param1) & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return m.MAV_RESULT_UNSUPPORTED
            main, sub = int(c.param2), int(c.param3)
            if main == MAIN_OFFBOARD and not self._stream_alive():
                return m.MAV_RESULT_TEMPORARILY_REJECTED
            if main == MAIN_OFFBOARD and self.reject_offboard > 0:
                self.reject_offboard -= 1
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

    @property
    def battery_pct(self) -> float:
        b = self.battery
        return 100.0 if math.isinf(b.capacity_s) else max(0.0, 100.0 * b.remaining_s / b.capacity_s)

    async def _physics(self) -> None:
        last = time.monotonic()
        while True:
            await asyncio.sleep(TICK_S)
            now = time.monotonic()  # the sleep overshoots: vehicle time follows the wall clock
            self.tick(min(now - last, 1.0) * self.speedup)
            last = now

    def tick(self, dt_s: float) -> None:
        """Advance the vehicle by ``dt_s`` vehicle seconds (motion, battery, failsafes)."""
        if self.fail_after_s is not None and self.sim_s >= self.fail_after_s:
            raise RuntimeError(f"fault injected after {self.fail_after_s:g} s of vehicle time")
        self.sim_s += dt_s
        target = self._target()
        before = list(self.pos)
        if target is None:
            self._leg = None
        else:
            self._follow(target)
            if not self.landed:
                self.took_off = True
        self.vel = [(a - b) / dt_s for a, b in zip(self.pos, before)]
        if not self.landed:
            self.battery.drain(dt_s)
            pct = self.battery_pct
            if pct <= BAT_EMERGEN_PCT and self.mode != (MAIN_AUTO, SUB_LAND):
                self._set_mode(MAIN_AUTO, SUB_LAND)
            elif pct <= BAT_CRIT_PCT and self.mode not in ((MAIN_AUTO, SUB_RTL), (MAIN_AUTO, SUB_LAND)):
                self._set_mode(MAIN_AUTO, SUB_RTL)
        if self.armed and self.landed and self.vehicle == "quad":
            if self.took_off and self.mode[1] in (SUB_LAND, SUB_RTL):
                self._disarm()  # PX4 disarms after landing
            elif not self.took_off and self.now() - self.armed_at > self.auto_disarm_s:
                self._disarm()  # COM_DISARM_PRFLT: no take-off within 10 s
        self._ground_crew()

    def _ground_crew(self) -> None:
        """Swap the battery of a landed, disarmed drone after ``swap_s`` (if set)."""
        if self.swap_s is None or self.vehicle != "quad" or self.armed or not self.landed or \
                self.battery.used_s <= 0:
            self._landed_at = None
            return
        if self._landed_at is None:
            self._landed_at = self.sim_s
        elif self.sim_s - self._landed_at >= self.swap_s:
            self.battery.swap()
            self._landed_at = None

    def _follow(self, target) -> None:
        """Move along a rest-to-rest trajectory to ``target``; a new target starts a new one."""
        yaw_sp = self.setpoint[3] if self.mode[0] == MAIN_OFFBOARD and self.setpoint else None
        goal = (tuple(round(c, 3) for c in target), None if yaw_sp is None else round(yaw_sp, 3))
        if self._leg is None or goal != self._leg[0]:
            traj = Trajectory(self.pos, self.yaw, self.speed, self.accel)
            dn, de = target[0] - self.pos[0], target[1] - self.pos[1]
            if self.vehicle == "rover" and math.hypot(dn, de) > 0.05:
                traj.turn(math.atan2(de, dn), self.turn_rate)  # NED yaw of the direction of travel
            traj.move(target)
            if self.vehicle == "quad" and yaw_sp is not None:
                traj.yaw_to(yaw_sp, self.turn_rate)
            self._leg = (goal, traj, self.sim_s)
        _, traj, t0 = self._leg
        pos, yaw = traj.at(self.sim_s - t0)
        self.pos, self.yaw = [float(c) for c in pos], float(yaw)
        if self.pos[2] > 0:
            self.pos[2] = 0.0

    # -- telemetry --------------------------------------------------------------------
    def geodetic(self, north_m: float, east_m: float) -> tuple[float, float]:
        """Latitude and longitude (deg) of a local NED point: flat earth about the mission
        origin (HOME_LAT_DEG, HOME_LON_DEG), which lies ``home_enu_m`` west-south of home."""
        n, e = self.home_enu_m[1] + north_m, self.home_enu_m[0] + east_m
        return (HOME_LAT_DEG + n / _M_PER_DEG_LAT,
                HOME_LON_DEG + e / (_M_PER_DEG_LAT * math.cos(math.radians(HOME_LAT_DEG))))

    def heartbeat(self) -> None:
        m = mavlink
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        kind = m.MAV_TYPE_QUADROTOR if self.vehicle == "quad" else m.MAV_TYPE_GROUND_ROVER
        status = m.MAV_STATE_ACTIVE if self.armed else m.MAV_STATE_STANDBY
        self.mav.send(self.mav.heartbeat_encode(kind, m.MAV_AUTOPILOT_PX4, base,
                                                px4_custom_mode(*self.mode), status))

    def _slow_telemetry(self) -> None:
        """HEARTBEAT, SYS_STATUS, BATTERY_STATUS, HOME_POSITION: 1 Hz."""
        m = mavlink
        self.heartbeat()
        sensors = (m.MAV_SYS_STATUS_SENSOR_3D_GYRO | m.MAV_SYS_STATUS_SENSOR_3D_ACCEL |
                   m.MAV_SYS_STATUS_SENSOR_3D_MAG | m.MAV_SYS_STATUS_SENSOR_GPS |
                   m.MAV_SYS_STATUS_PREARM_CHECK)
        pct = self.battery_pct
        volts_mv = int(14000 + 2800 * pct / 100)  # 4S LiPo, linear between 14.0 and 16.8 V
        remaining = self.battery.remaining_s
        self.mav.send(self.mav.sys_status_encode(sensors, sensors, sensors, 100, volts_mv, 500,
                                                 int(pct), 0, 0, 0, 0, 0, 0))
        state = (m.MAV_BATTERY_CHARGE_STATE_EMERGENCY if pct <= BAT_EMERGEN_PCT else
                 m.MAV_BATTERY_CHARGE_STATE_CRITICAL if pct <= BAT_CRIT_PCT else
                 m.MAV_BATTERY_CHARGE_STATE_OK)
        self.mav.send(self.mav.battery_status_encode(
            0, m.MAV_BATTERY_FUNCTION_ALL, m.MAV_BATTERY_TYPE_LIPO, 2500, [volts_mv // 4] * 4 + [65535] * 6,
            500, -1, -1, int(pct), 0 if math.isinf(remaining) else int(remaining), state))
        home_lat, home_lon = self.geodetic(0.0, 0.0)
        self.mav.send(self.mav.home_position_encode(
            int(home_lat * 1e7), int(home_lon * 1e7), int(HOME_ALT_M * 1000),
            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0))

    def _position_telemetry(self) -> None:
        """LOCAL_POSITION_NED and GLOBAL_POSITION_INT: 30 Hz of vehicle time."""
        t_ms = int(self.now() * 1000) & 0xFFFFFFFF
        self.mav.send(self.mav.local_position_ned_encode(t_ms, *self.pos, *self.vel))
        lat, lon = self.geodetic(self.pos[0], self.pos[1])
        hdg = int(math.degrees(self.yaw) % 360 * 100)
        self.mav.send(self.mav.global_position_int_encode(
            t_ms, int(lat * 1e7), int(lon * 1e7), int((HOME_ALT_M - self.pos[2]) * 1000),
            int(-self.pos[2] * 1000), *(int(v * 100) for v in self.vel), hdg))

    async def _telemetry(self) -> None:
        """PX4's rates (HEARTBEAT and status 1 Hz, EXTENDED_SYS_STATE 5 Hz, position 30 Hz)
        in vehicle time, as SITL's speed factor runs them, each capped in wall time (20, 50,
        100 Hz). The safety timers (auto-disarm, offboard loss) stay on wall time."""
        def period(hz, cap_hz):
            return 1.0 / min(hz * self.speedup, cap_hz)

        slow, ext, fast = period(1, 20), period(5, 50), period(30, 100)
        next_slow = next_ext = time.monotonic()
        while True:
            now = time.monotonic()
            if now >= next_slow:
                self._slow_telemetry()
                next_slow = max(next_slow + slow, now)
            if now >= next_ext:
                landed = mavlink.MAV_LANDED_STATE_ON_GROUND if self.landed else mavlink.MAV_LANDED_STATE_IN_AIR
                self.mav.send(self.mav.extended_sys_state_encode(0, landed))
                next_ext = max(next_ext + ext, now)
            self._position_telemetry()
            await asyncio.sleep(fast)
