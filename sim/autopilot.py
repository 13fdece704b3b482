"""A MAVLink autopilot emulator that behaves on the wire as PX4 does (a simulation).

The vehicle: PX4's custom modes in HEARTBEAT (boots in AUTO.LOITER, "Hold"), arming and
disarming with PX4's rules, DO_SET_MODE refused with TEMPORARILY_REJECTED without an
offboard setpoint stream, OFFBOARD position control from SET_POSITION_TARGET_LOCAL_NED,
the offboard-loss failsafe, take-off, land, return-to-launch and a ground station's "go
to" (DO_REPOSITION). Frame: local NED (m) about home.

Two MAVLink links, as PX4 SITL runs them (``px4-rc.mavlink``): the companion's (onboard
mode) binds UDP 14580+i and sends to 14540+i, a ground station's (normal mode) binds
18570+i and sends to 14550; each adopts the first peer it hears as its partner
(sim.px4_link). What the links stream and what a message says: sim.px4_messages.
Parameters with PX4's names, types and defaults: sim.px4_params. Those the emulator
models change its behaviour when set: COM_OF_LOSS_T (offboard-loss timeout),
COM_OBL_RC_ACT (what that loss does), COM_DISARM_PRFLT (disarm after arming without
take-off), COM_DISARM_LAND (disarm after landing), MIS_TAKEOFF_ALT, RTL_RETURN_ALT,
MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/_DN, MPC_ACC_HOR, MPC_YAWRAUTO_MAX (a quad's motion),
BAT_LOW/CRIT/EMERGEN_THR and COM_LOW_BAT_ACT (the battery failsafe). The constructor's
vehicle settings are the airframe's values of those parameters. PX4 applies BAT_*_THR
and MAV_SYS_ID only at reboot; the emulator applies the thresholds at once and keeps the
system id it started with.

Commands, as PX4 1.14's commander answers them: a NaN or out-of-range value where an
integer is expected is DENIED; an unknown AUTO sub-mode ("Unsupported auto mode"), Mission
without a mission and the stick-driven modes (no RC here) are TEMPORARILY_REJECTED;
NAV_TAKEOFF's param7 is the AMSL altitude, raised to at least MIS_TAKEOFF_ALT above the
vehicle ("Using minimum takeoff altitude"), MIS_TAKEOFF_ALT when NaN. COMMAND_INT carries
DO_REPOSITION and NAV_TAKEOFF; other commands in it are UNSUPPORTED. STATUSTEXT tells a
crew what PX4 would: arming, "Takeoff detected", landing, failsafes, rejections (texts
without PX4's trailing tab, which marks texts its events protocol also carries).

Motion and battery come from ``sim.kinematics``, as for the simulated driver: each new
target (setpoint, take-off, land, RTL stage, hold point) starts a rest-to-rest
:class:`~sim.kinematics.Trajectory` from where the vehicle is (trapezoidal speed profile;
a rover first turns on the spot to face the target; a multicopter yaws to the setpoint's
yaw while it flies), and a :class:`~sim.kinematics.Battery` drains while airborne.
Optionally a ground crew swaps the battery of a landed, disarmed drone after ``swap_s``.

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
from sim.px4_link import Link, int_param
from sim.px4_params import Parameters, airframe_values, finite_or
from swarm.autopilot_modes import MAIN_AUTO, MAIN_OFFBOARD, POSITION_MASKS, SUB_LAND, SUB_LOITER, SUB_RTL, SUB_TAKEOFF
from swarm.background import Background

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

TICK_S = 0.02
HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_M = 48.0833, 11.2833, 590.0
"""Where the emulated home is on the globe (flat-earth around it), for GLOBAL_POSITION_INT."""
_M_PER_DEG_LAT = 111_320.0


# PX4's other modes, for answering DO_SET_MODE as its commander does (px4_custom_mode.h)
_STICK_MODES = {1: "Manual", 2: "Altitude", 3: "Position", 5: "Acro", 7: "Stabilized"}
"""Main modes that fly on RC sticks: the emulator has none, as a PX4 without RC."""
_SUB_MISSION = 4
_AUTO_CANNOT = {8: "Follow Target", 9: "Precision Land"}
"""AUTO sub-modes PX4 has and the emulator cannot fly."""
_AUTO_FLIES = (SUB_TAKEOFF, SUB_LOITER, SUB_RTL, SUB_LAND)
_MISSION_PLANNER = 190
"""MAV_COMP_ID_MISSIONPLANNER: PX4 prints "Switching to ... not available" only for it."""
_FORCE_DISARM = 21196
_RELATIVE_FRAMES = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
_AMSL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)
_MOTION_PARAMS = ("MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_ACC_HOR", "MPC_YAWRAUTO_MAX")


class _ModeRequest:
    """A SET_MODE message in the shape of DO_SET_MODE's parameters."""

    def __init__(self, base: int, main: int, sub: int, src_component: int):
        self.param1, self.param2, self.param3 = float(base), float(main), float(sub)
        self._src = src_component

    def get_srcComponent(self) -> int:
        return self._src


class Px4Emulator:
    """One emulated PX4 vehicle, instance ``instance``.

    Parameters
    ----------
    instance : int
        System id 1 + instance. The companion's link binds UDP 14580+instance and sends
        to 14540+instance on ``host``; the ground station's binds 18570+instance.
    vehicle : {"quad", "rover"}
    failsafe : {"hold", "rtl"}
        What offboard loss falls back to (COM_OBL_RC_ACT 5 or 3).
    speed_mps, accel_mps2, turn_rate_dps : float
        Speed, acceleration and turn-rate limits of the point-mass model (a quad's
        MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/_DN, MPC_ACC_HOR and MPC_YAWRAUTO_MAX).
    auto_disarm_s, offboard_loss_s, takeoff_alt_m, rtl_alt_m : float
        COM_DISARM_PRFLT, COM_OF_LOSS_T, MIS_TAKEOFF_ALT, RTL_RETURN_ALT.
    gcs_port : int or None
        Where the ground-station link sends until it hears a ground station (PX4 SITL:
        14550, every instance); None: no ground-station link. Tests running in parallel
        give each emulator its own.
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
                 swap_s: float | None = None, reject_offboard: int = 0, fail_after_s: float | None = None,
                 gcs_port: int | None = 14550):
        if vehicle not in ("quad", "rover"):
            raise ValueError(f"vehicle {vehicle!r}, expected quad or rover")
        if failsafe not in ("hold", "rtl"):
            raise ValueError(f"failsafe {failsafe!r}, expected hold or rtl")
        if not 0 <= instance <= 254:
            raise ValueError(f"instance {instance}: expected 0 .. 254 (system id 1 + instance is one byte)")
        self.instance, self.vehicle = instance, vehicle
        self.sysid = 1 + instance
        self.speed, self.accel, self.turn_rate = speed_mps, accel_mps2, math.radians(turn_rate_dps)
        self.host = host
        self.params = Parameters(vehicle, airframe_values(
            instance=instance, vehicle=vehicle, failsafe=failsafe, speed_mps=speed_mps, accel_mps2=accel_mps2,
            yaw_rate_dps=turn_rate_dps, offboard_loss_s=offboard_loss_s, auto_disarm_s=auto_disarm_s,
            takeoff_alt_m=takeoff_alt_m, rtl_alt_m=rtl_alt_m))
        self.links = [Link(self, "offboard", "onboard", (host, 14580 + instance), (host, 14540 + instance))]
        if gcs_port is not None:
            self.links.append(Link(self, "gcs", "normal", (host, 18570 + instance), (host, gcs_port)))
        self.local, self.remote = self.links[0].local, self.links[0].remote
        self.speedup = speedup
        self.home_enu_m = (float(home_enu_m[0]), float(home_enu_m[1]))
        self.home_alt_m = HOME_ALT_M
        self.battery = Battery(flight_time_s if vehicle == "quad" else None, 0.0, swap_s or 0.0)
        self.swap_s = swap_s
        self.reject_offboard = reject_offboard
        self.fail_after_s = fail_after_s
        self.t0 = time.monotonic()
        self.t0_ns = time.monotonic_ns()
        self.sim_s = 0.0
        """Vehicle time: advances ``speedup`` times faster than the wall clock."""
        self.mode = (MAIN_AUTO, SUB_LOITER)  # PX4 boots in Hold
        self.armed = False
        self.armed_at = 0.0
        self.took_off = False
        self.pos = [0.0, 0.0, 0.0]  # NED, m
        self.vel = [0.0, 0.0, 0.0]
        self.acc = [0.0, 0.0, 0.0]
        self.yaw = 0.0  # NED yaw: 0 = north, clockwise
        self.yaw_rate = 0.0
        self.hold = [0.0, 0.0, 0.0]
        self.takeoff_z = -takeoff_alt_m
        self.setpoint = None
        self.setpoint_at = -math.inf
        self.rtl_stage = 0
        self._rtl_z = 0.0
        self._leg: tuple | None = None
        """(goal, Trajectory, vehicle time of its start) of the current move: one value, so
        that a trajectory and the goal it leads to are only ever dropped together."""
        self._landed_at = None
        self._touchdown_at: float | None = None
        self._battery_level = 0  # 0 ok, 1 low, 2 critical, 3 emergency: each told once
        self.background = Background(logging.getLogger(f"{__name__}.{instance}"))
        self.commands: list[tuple[int, int]] = []
        """(command, result) of every COMMAND_LONG and COMMAND_INT answered, for inspection."""
        self.seen: set[tuple[int, int]] = set()
        """(system, component) of every sender heard, on any link."""
        self.texts: list[tuple[int, str]] = []
        """(severity, text) of every STATUSTEXT sent, for inspection."""

    # -- lifecycle --------------------------------------------------------------------
    async def start(self) -> "Px4Emulator":
        try:
            for link in self.links:
                await link.open()
        except OSError:
            for link in self.links:
                link.close()
            raise
        self.background.start(self._physics(), f"PX4 emulator {self.instance} physics")
        self.background.start(self._telemetry(), f"PX4 emulator {self.instance} telemetry")
        return self

    async def until(self, *events) -> None:
        """Until one of ``events`` is set; raises TaskCrashed as soon as the emulator crashes."""
        await self.background.until(*events)

    async def stop(self) -> None:
        await self.background.cancel()
        for link in self.links:
            link.close()

    # -- state ------------------------------------------------------------------------
    def now(self) -> float:
        return time.monotonic() - self.t0

    @property
    def landed(self) -> bool:
        return self.vehicle == "rover" or self.pos[2] > -0.05

    @property
    def offboard_loss_s(self) -> float:
        return max(0.0, finite_or(self.params["COM_OF_LOSS_T"], 1.0))

    def statustext(self, severity: int, text: str) -> None:
        """A STATUSTEXT on every link (PX4's mavlink log reaches all of them)."""
        self.texts.append((severity, text))
        for link in self.links:
            link.send(link.mav.statustext_encode(severity, text.encode()[:50]))

    def _set_mode(self, main: int, sub: int = 0) -> None:
        if (main, sub) == (MAIN_AUTO, SUB_TAKEOFF) and self.mode != (MAIN_AUTO, SUB_TAKEOFF):
            self.takeoff_z = self.pos[2] - self._min_takeoff_m()
        self.mode = (main, sub)
        if self.mode == (MAIN_AUTO, SUB_LOITER):
            self.hold = list(self.pos)
        if self.mode == (MAIN_AUTO, SUB_RTL):
            self.rtl_stage = 0

    def _disarm(self, why: str) -> None:
        """End the sortie: nothing of it may steer the next one (arming starts afresh)."""
        if self.armed:
            self.statustext(mavlink.MAV_SEVERITY_INFO, f"Disarmed by {why}")
        self.armed, self.took_off = False, False
        self._leg = None
        self.rtl_stage = 0
        self._touchdown_at = None
        if not self.landed:
            self.pos[2] = 0.0  # motors off in the air: the drone drops where it is
        self.hold = list(self.pos)  # a re-armed vehicle holds where it stands
        self.vel = [0.0, 0.0, 0.0]

    def _stream_alive(self) -> bool:
        return self.now() - self.setpoint_at <= self.offboard_loss_s

    def _min_takeoff_m(self) -> float:
        return max(0.0, finite_or(self.params["MIS_TAKEOFF_ALT"], 2.5))

    def local_of(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """Local (north, east) of a latitude and longitude: the inverse of :meth:`geodetic`."""
        n = (lat_deg - HOME_LAT_DEG) * _M_PER_DEG_LAT
        e = (lon_deg - HOME_LON_DEG) * _M_PER_DEG_LAT * math.cos(math.radians(HOME_LAT_DEG))
        return n - self.home_enu_m[1], e - self.home_enu_m[0]

    def param_changed(self, name: str) -> None:
        """A parameter was set: the next move follows new motion limits at once."""
        if name in _MOTION_PARAMS:
            self._leg = None

    # -- messages ---------------------------------------------------------------------
    def handle(self, msg) -> None:
        """A message about the vehicle (a link answers the others itself)."""
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED" and msg.target_system in (0, self.sysid):
            if msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED and msg.type_mask in POSITION_MASKS \
                    and all(math.isfinite(v) for v in (msg.x, msg.y, msg.z)):
                self.setpoint = [msg.x, msg.y, msg.z, msg.yaw if msg.type_mask == 2552 else None]
                self.setpoint_at = self.now()
        elif kind == "SET_MODE" and msg.target_system == self.sysid:
            # the old way to change mode: PX4 makes a DO_SET_MODE of it and sends no ACK
            main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
            self._set_mode_command(_ModeRequest(msg.base_mode, main, sub, msg.get_srcComponent()))

    def command(self, c, is_int: bool) -> int:
        """The result of a vehicle command (COMMAND_LONG, or COMMAND_INT when ``is_int``)."""
        m = mavlink
        if is_int:
            if c.command == m.MAV_CMD_DO_REPOSITION:
                return self._reposition(c, c.x, c.y, c.z, c.frame)
            if c.command == m.MAV_CMD_NAV_TAKEOFF:
                return self._takeoff(c.z + self.home_alt_m if c.frame in _RELATIVE_FRAMES else c.z)
            return m.MAV_RESULT_UNSUPPORTED
        if c.command == m.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(c)
        if c.command == m.MAV_CMD_DO_SET_MODE:
            return self._set_mode_command(c)
        if c.command == m.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(c.param7)
        if c.command == m.MAV_CMD_DO_REPOSITION:
            x = c.param5 * 1e7 if math.isfinite(c.param5) else 2147483647
            y = c.param6 * 1e7 if math.isfinite(c.param6) else 2147483647
            return self._reposition(c, x, y, c.param7, m.MAV_FRAME_GLOBAL)
        if c.command == m.MAV_CMD_NAV_LAND:
            self._set_mode(MAIN_AUTO, SUB_LAND)
            self.statustext(m.MAV_SEVERITY_INFO, "Landing at current position")
            return m.MAV_RESULT_ACCEPTED
        if c.command == m.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._set_mode(MAIN_AUTO, SUB_RTL)
            self.statustext(m.MAV_SEVERITY_INFO, "Returning to launch")
            return m.MAV_RESULT_ACCEPTED
        if c.command == m.MAV_CMD_MISSION_START:
            self.statustext(m.MAV_SEVERITY_CRITICAL, "Mission start denied! No valid mission")
            return m.MAV_RESULT_DENIED
        return m.MAV_RESULT_UNSUPPORTED

    def _arm_disarm(self, c) -> int:
        m = mavlink
        action = int_param(c.param1, 0, 1)
        if action is None:
            self.statustext(m.MAV_SEVERITY_CRITICAL, f"Unsupported ARM_DISARM param: {c.param1:.3f}")
            return m.MAV_RESULT_DENIED
        if action == 1:
            if not self.armed:
                self.armed, self.armed_at, self.took_off = True, self.now(), False
                self._touchdown_at = None
                self.statustext(m.MAV_SEVERITY_INFO, "Armed by external command")
            return m.MAV_RESULT_ACCEPTED
        forced = math.isfinite(c.param2) and round(c.param2) == _FORCE_DISARM
        if not self.landed and not forced:  # PX4 refuses an in-air disarm unless forced
            self.statustext(m.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return m.MAV_RESULT_DENIED
        self._disarm("external command")
        return m.MAV_RESULT_ACCEPTED

    def _reject_mode(self, c, name: str) -> int:
        if c.get_srcComponent() == _MISSION_PLANNER:
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Switching to {name} is currently not available")
        return mavlink.MAV_RESULT_TEMPORARILY_REJECTED

    def _set_mode_command(self, c) -> int:
        m = mavlink
        base, main, sub = (int_param(p, 0, 255) for p in (c.param1, c.param2, c.param3))
        if base is None or main is None or sub is None:
            return m.MAV_RESULT_DENIED
        if not base & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:  # PX4 reads the base mode alone
            if base & m.MAV_MODE_FLAG_AUTO_ENABLED:
                return self._reject_mode(c, "Mission")
            if base & m.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED:
                return self._reject_mode(c, "Manual")
            return m.MAV_RESULT_ACCEPTED  # nothing asked for: PX4 changes nothing and accepts
        if main == MAIN_OFFBOARD:
            if not self._stream_alive():
                return self._reject_mode(c, "Offboard")
            if self.reject_offboard > 0:
                self.reject_offboard -= 1
                return self._reject_mode(c, "Offboard")
            self._set_mode(MAIN_OFFBOARD, 0)
            return m.MAV_RESULT_ACCEPTED
        if main == MAIN_AUTO:
            if sub in (0, _SUB_MISSION):
                return self._reject_mode(c, "Mission")  # no mission: Mission cannot run
            if sub in _AUTO_CANNOT or (sub == SUB_TAKEOFF and self.vehicle == "rover"):
                return self._reject_mode(c, _AUTO_CANNOT.get(sub, "Takeoff"))
            if sub not in _AUTO_FLIES:
                self.statustext(m.MAV_SEVERITY_CRITICAL, "Unsupported auto mode")
                return m.MAV_RESULT_TEMPORARILY_REJECTED
            self._set_mode(MAIN_AUTO, sub)
            return m.MAV_RESULT_ACCEPTED
        if main in _STICK_MODES:
            return self._reject_mode(c, _STICK_MODES[main])
        return m.MAV_RESULT_ACCEPTED  # a main mode PX4 does not know: its commander changes nothing

    def _takeoff(self, alt_amsl_m: float) -> int:
        """PX4's navigator: climb to ``alt_amsl_m``, at least MIS_TAKEOFF_ALT above where the
        vehicle is; MIS_TAKEOFF_ALT when it is NaN."""
        m = mavlink
        if not self.armed or self.vehicle == "rover":
            return m.MAV_RESULT_DENIED
        min_alt = self._min_takeoff_m()
        lowest = self.home_alt_m - self.pos[2] + min_alt
        if not math.isfinite(alt_amsl_m):
            alt_amsl_m = lowest
            self.statustext(m.MAV_SEVERITY_INFO, f"Using minimum takeoff altitude: {min_alt:.2f} m")
        elif alt_amsl_m < lowest:
            if alt_amsl_m < lowest - 0.1:
                self.statustext(m.MAV_SEVERITY_CRITICAL, f"Using minimum takeoff altitude: {min_alt:.2f} m")
            alt_amsl_m = lowest
        self._set_mode(MAIN_AUTO, SUB_TAKEOFF)
        self.takeoff_z = -(alt_amsl_m - self.home_alt_m)
        return m.MAV_RESULT_ACCEPTED

    def _reposition(self, c, x: float, y: float, z: float, frame: int) -> int:
        """A ground station's "go to": Hold, at the given place (degrees * 1e7, altitude in
        ``frame``) when armed and flying (a rover: armed); unchanged fields keep their value."""
        m = mavlink
        flags = int_param(c.param2, 0, 0xFFFF)
        if flags is None:
            return m.MAV_RESULT_DENIED
        if not flags & 1 or flags & ~1:  # PX4 takes only "change mode", and needs it
            return m.MAV_RESULT_UNSUPPORTED
        if frame not in _AMSL_FRAMES + _RELATIVE_FRAMES:
            return m.MAV_RESULT_DENIED
        self._set_mode(MAIN_AUTO, SUB_LOITER)
        if self.armed and (self.vehicle == "rover" or not self.landed):
            north, east = self.pos[0], self.pos[1]
            if x != 2147483647 and y != 2147483647:
                north, east = self.local_of(x / 1e7, y / 1e7)
            down = self.pos[2]
            if math.isfinite(z):
                down = -(z if frame in _RELATIVE_FRAMES else z - self.home_alt_m)
            self.hold = [north, east, 0.0 if self.vehicle == "rover" else min(down, 0.0)]
        return m.MAV_RESULT_ACCEPTED

    # -- behaviour --------------------------------------------------------------------
    def _offboard_lost(self) -> None:
        m = mavlink
        action = self.params["COM_OBL_RC_ACT"]
        name = {3: "Return", 4: "Land", 6: "Terminate", 7: "Disarm"}.get(action, "Hold")
        self.statustext(m.MAV_SEVERITY_CRITICAL, f"Failsafe: offboard control lost, {name}")
        if action in (6, 7):
            self._disarm("failsafe")
        else:
            self._set_mode(MAIN_AUTO, {3: SUB_RTL, 4: SUB_LAND}.get(action, SUB_LOITER))

    def _target(self):
        main, sub = self.mode
        if not self.armed:
            return None
        if main == MAIN_OFFBOARD:
            if not self._stream_alive():
                self._offboard_lost()
                return self._target()
            x, y, z, yaw = self.setpoint
            if yaw is not None:
                self.yaw = yaw
            return [x, y, 0.0 if self.vehicle == "rover" else z]
        if sub == SUB_TAKEOFF:
            target = [self.pos[0], self.pos[1], self.takeoff_z]
            if self.pos[2] <= self.takeoff_z + 0.1:
                self._set_mode(MAIN_AUTO, SUB_LOITER)
                self.hold = target  # Hold at the take-off altitude, not where Hold began
            return target
        if sub == SUB_LAND:
            return [self.pos[0], self.pos[1], 0.0]
        if sub == SUB_RTL:
            rtl_alt = max(0.0, finite_or(self.params["RTL_RETURN_ALT"], 5.0))
            if self.vehicle == "rover":
                return [0.0, 0.0, 0.0]
            if self.rtl_stage == 0:  # climb to RTL_RETURN_ALT, unless already higher
                self._rtl_z = min(self.pos[2], -rtl_alt)
                if self.pos[2] > self._rtl_z + 0.2:
                    return [self.pos[0], self.pos[1], self._rtl_z]
                self.rtl_stage = 1
            if math.hypot(self.pos[0], self.pos[1]) > 0.3:
                return [0.0, 0.0, self._rtl_z]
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
        before, vel_before, yaw_before = list(self.pos), list(self.vel), self.yaw
        if target is None:
            self._leg = None
        else:
            self._follow(target)
            if not self.landed and not self.took_off:
                self.took_off = True
                self.statustext(mavlink.MAV_SEVERITY_INFO, "Takeoff detected")
        self.vel = [(a - b) / dt_s for a, b in zip(self.pos, before)]
        self.acc = [(a - b) / dt_s for a, b in zip(self.vel, vel_before)]
        self.yaw_rate = math.remainder(self.yaw - yaw_before, math.tau) / dt_s
        if not self.landed:
            self.battery.drain(dt_s)
            self._battery_failsafe()
        elif self._battery_level and self.battery_pct > 100 * self.params["BAT_LOW_THR"]:
            self._battery_level = 0  # a fresh battery
        self._auto_disarm()
        self._ground_crew()

    def _battery_failsafe(self) -> None:
        m, p = mavlink, self.params
        pct, action = self.battery_pct, p["COM_LOW_BAT_ACT"]
        level = 3 if pct <= 100 * p["BAT_EMERGEN_THR"] else 2 if pct <= 100 * p["BAT_CRIT_THR"] else \
            1 if pct <= 100 * p["BAT_LOW_THR"] else 0
        if level > self._battery_level:
            severity, word = {1: (m.MAV_SEVERITY_WARNING, "Low"), 2: (m.MAV_SEVERITY_CRITICAL, "Critical"),
                              3: (m.MAV_SEVERITY_EMERGENCY, "Emergency")}[level]
            self.statustext(severity, f"{word} battery level: {pct:.0f} %")
        self._battery_level = max(self._battery_level, level)
        if action in (2, 3) and level >= 2:
            land = level == 3 or action == 2
            if land and self.mode != (MAIN_AUTO, SUB_LAND):
                self._set_mode(MAIN_AUTO, SUB_LAND)
            elif not land and self.mode not in ((MAIN_AUTO, SUB_RTL), (MAIN_AUTO, SUB_LAND)):
                self._set_mode(MAIN_AUTO, SUB_RTL)

    def _auto_disarm(self) -> None:
        """COM_DISARM_LAND after landing (vehicle time), COM_DISARM_PRFLT after arming
        without take-off (wall time, as the companion that armed it waits)."""
        if not (self.armed and self.vehicle == "quad"):
            return
        if not self.landed:
            self._touchdown_at = None
            return
        if self.took_off:
            if self._touchdown_at is None:
                self._touchdown_at = self.sim_s
                self.statustext(mavlink.MAV_SEVERITY_INFO, "Landing detected")
            after = finite_or(self.params["COM_DISARM_LAND"], 2.0)
            if after > 0 and self.sim_s - self._touchdown_at >= after:
                self._disarm("landing")
            return
        after = finite_or(self.params["COM_DISARM_PRFLT"], 10.0)
        if after > 0 and self.now() - self.armed_at > after:
            self._disarm("auto preflight disarming")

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

    def _leg_limits(self, target) -> tuple[float, float, float]:
        """(speed, acceleration, yaw rate) of a straight leg to ``target``. A quad's speed
        along the line is at most MPC_XY_VEL_MAX, and less where its vertical part would
        exceed MPC_Z_VEL_MAX_UP (climb) or _DN (descent). PX4 limits the horizontal and the
        vertical speed apart, so that a climbing PX4 flies a little faster along a slanted
        line; the point mass keeps one speed along it, as sim.kinematics and the simulated
        driver fly. A rover's limits are its settings (no MPC_* in a PX4 rover)."""
        if self.vehicle == "rover":
            return self.speed, self.accel, self.turn_rate
        p = self.params
        xy = max(0.01, finite_or(p["MPC_XY_VEL_MAX"], self.speed))
        z_lim = max(0.01, finite_or(p["MPC_Z_VEL_MAX_UP" if target[2] < self.pos[2] else "MPC_Z_VEL_MAX_DN"],
                                    self.speed))
        v = abs(target[2] - self.pos[2])
        length = math.dist(target, self.pos)
        speed = min(xy, z_lim * length / v if v > 1e-9 else math.inf)
        accel = max(0.1, finite_or(p["MPC_ACC_HOR"], self.accel))
        yaw_rate = math.radians(max(1.0, finite_or(p["MPC_YAWRAUTO_MAX"], math.degrees(self.turn_rate))))
        return speed, accel, yaw_rate

    def _follow(self, target) -> None:
        """Move along a rest-to-rest trajectory to ``target``; a new target starts a new one."""
        yaw_sp = self.setpoint[3] if self.mode[0] == MAIN_OFFBOARD and self.setpoint else None
        goal = (tuple(round(c, 3) for c in target), None if yaw_sp is None else round(yaw_sp, 3))
        if self._leg is None or goal != self._leg[0]:
            speed, accel, yaw_rate = self._leg_limits(target)
            traj = Trajectory(self.pos, self.yaw, speed, accel)
            dn, de = target[0] - self.pos[0], target[1] - self.pos[1]
            if self.vehicle == "rover" and math.hypot(dn, de) > 0.05:
                traj.turn(math.atan2(de, dn), yaw_rate)  # NED yaw of the direction of travel
            traj.move(target)
            if self.vehicle == "quad" and yaw_sp is not None:
                traj.yaw_to(yaw_sp, yaw_rate)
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

    async def _telemetry(self) -> None:
        """Every link's streams at PX4's rates (sim.px4_messages.RATES_HZ) in vehicle time,
        as SITL's speed factor runs them, none faster than the physics tick in wall time.
        The safety timers (auto-disarm, offboard loss) stay on wall time."""
        while True:
            now = time.monotonic()
            for link in self.links:
                link.stream(now)
            await asyncio.sleep(TICK_S)
