"""What the emulated PX4 says about its vehicle: one encoder per telemetry message, the
rates PX4 streams them at, and AUTOPILOT_VERSION.

Decides the content of every message the emulator streams or sends on request, and the
default rate of each stream per link mode, from PX4's ``Mavlink::configure_streams_to_default``
(``mavlink_main.cpp``): the companion's link runs in ``onboard`` mode, a ground station's
in ``normal`` mode. PX4 streams far more; these are the messages it sends that the emulator
has something true to put in. GPS_RAW_INT is "unlimited" on an onboard link in PX4 (sent at
each GPS fix); the emulator's receiver fixes at 10 Hz.

Frames: the vehicle's state is local NED about home (m); the globe is flat about
``HOME_LAT_DEG, HOME_LON_DEG`` at ``HOME_ALT_M`` AMSL (see ``Px4Emulator.geodetic``).
"""

from __future__ import annotations

import math
import os

from swarm.autopilot_modes import px4_custom_mode

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

M = mavlink
RATES_HZ = {
    # message id: (onboard link, normal link), Hz of vehicle time
    M.MAVLINK_MSG_ID_HEARTBEAT: (1.0, 1.0),
    M.MAVLINK_MSG_ID_SYS_STATUS: (5.0, 1.0),
    M.MAVLINK_MSG_ID_BATTERY_STATUS: (0.5, 0.5),
    M.MAVLINK_MSG_ID_HOME_POSITION: (0.5, 0.5),
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: (5.0, 1.0),
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: (30.0, 1.0),
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (50.0, 5.0),
    M.MAVLINK_MSG_ID_ATTITUDE: (100.0, 15.0),
    M.MAVLINK_MSG_ID_GPS_RAW_INT: (10.0, 1.0),
    M.MAVLINK_MSG_ID_VFR_HUD: (10.0, 4.0),
}
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)
"""PX4's AUTOPILOT_VERSION capabilities (``Mavlink::send_autopilot_capabilities``) less
what the emulator does not do: FTP (answered with a NAK so that clients fall back to the
parameter protocol at once; advertising it would make them try it first), attitude and
actuator targets, flight termination."""
FLIGHT_SW_VERSION = (1 << 24) | (14 << 16) | (3 << 8) | 255
"""v1.14.3, FIRMWARE_VERSION_TYPE_OFFICIAL: major << 24 | minor << 16 | patch << 8 | type."""
GRAVITY = 9.81
HOVER_THROTTLE_PCT = 50


def time_boot_ms(emu) -> int:
    return int(emu.now() * 1000) & 0xFFFFFFFF


def heartbeat(emu, mav):
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if emu.armed else 0)
    kind = M.MAV_TYPE_QUADROTOR if emu.vehicle == "quad" else M.MAV_TYPE_GROUND_ROVER
    status = M.MAV_STATE_ACTIVE if emu.armed else M.MAV_STATE_STANDBY
    return mav.heartbeat_encode(kind, M.MAV_AUTOPILOT_PX4, base, px4_custom_mode(*emu.mode), status)


def _volts_mv(pct: float) -> int:
    return int(14000 + 2800 * pct / 100)  # 4S LiPo, linear between 14.0 and 16.8 V


def sys_status(emu, mav):
    sensors = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
               | M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_PREARM_CHECK)
    pct = emu.battery_pct
    return mav.sys_status_encode(sensors, sensors, sensors, 100, _volts_mv(pct), 500, int(pct), 0, 0, 0, 0, 0, 0)


def battery_status(emu, mav):
    pct, remaining = emu.battery_pct, emu.battery.remaining_s
    crit, emergen = 100 * emu.params["BAT_CRIT_THR"], 100 * emu.params["BAT_EMERGEN_THR"]
    state = (M.MAV_BATTERY_CHARGE_STATE_EMERGENCY if pct <= emergen else
             M.MAV_BATTERY_CHARGE_STATE_CRITICAL if pct <= crit else
             M.MAV_BATTERY_CHARGE_STATE_LOW if pct <= 100 * emu.params["BAT_LOW_THR"] else
             M.MAV_BATTERY_CHARGE_STATE_OK)
    volts = _volts_mv(pct)
    return mav.battery_status_encode(0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 2500,
                                     [volts // 4] * 4 + [65535] * 6, 500, -1, -1, int(pct),
                                     0 if math.isinf(remaining) else int(remaining), state)


def home_position(emu, mav):
    lat, lon = emu.geodetic(0.0, 0.0)
    return mav.home_position_encode(int(lat * 1e7), int(lon * 1e7), int(emu.home_alt_m * 1000),
                                    0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)


def extended_sys_state(emu, mav):
    landed = M.MAV_LANDED_STATE_ON_GROUND if emu.landed else M.MAV_LANDED_STATE_IN_AIR
    return mav.extended_sys_state_encode(0, landed)


def local_position_ned(emu, mav):
    return mav.local_position_ned_encode(time_boot_ms(emu), *emu.pos, *emu.vel)


def global_position_int(emu, mav):
    lat, lon = emu.geodetic(emu.pos[0], emu.pos[1])
    hdg = int(math.degrees(emu.yaw) % 360 * 100)
    return mav.global_position_int_encode(time_boot_ms(emu), int(lat * 1e7), int(lon * 1e7),
                                          int((emu.home_alt_m - emu.pos[2]) * 1000), int(-emu.pos[2] * 1000),
                                          *(int(v * 100) for v in emu.vel), hdg)


def attitude(emu, mav):
    """A point mass has no attitude of its own: a multicopter tilts to accelerate, so roll
    and pitch are the tilt that gives the horizontal acceleration at hover thrust."""
    roll = pitch = 0.0
    if emu.vehicle == "quad" and not emu.landed:
        an, ae = emu.acc[0], emu.acc[1]
        c, s = math.cos(emu.yaw), math.sin(emu.yaw)
        fwd, right = an * c + ae * s, -an * s + ae * c
        pitch, roll = -math.atan2(fwd, GRAVITY), math.atan2(right, GRAVITY)
    yaw = math.atan2(math.sin(emu.yaw), math.cos(emu.yaw))
    return mav.attitude_encode(time_boot_ms(emu), roll, pitch, yaw, 0.0, 0.0, emu.yaw_rate)


def gps_raw_int(emu, mav):
    lat, lon = emu.geodetic(emu.pos[0], emu.pos[1])
    alt_mm = int((emu.home_alt_m - emu.pos[2]) * 1000)
    speed = math.hypot(emu.vel[0], emu.vel[1])
    cog = int(math.degrees(math.atan2(emu.vel[1], emu.vel[0])) % 360 * 100) if speed > 0.2 else 65535
    return mav.gps_raw_int_encode(int(emu.now() * 1e6), M.GPS_FIX_TYPE_3D_FIX, int(lat * 1e7), int(lon * 1e7),
                                  alt_mm, 70, 110, int(speed * 100), cog, 12, alt_mm, 500, 800, 200, 0)


def vfr_hud(emu, mav):
    speed = math.hypot(emu.vel[0], emu.vel[1])
    throttle = HOVER_THROTTLE_PCT if emu.armed and not emu.landed else 0
    return mav.vfr_hud_encode(speed, speed, int(math.degrees(emu.yaw) % 360), throttle,
                              emu.home_alt_m - emu.pos[2], -emu.vel[2])


ENCODERS = {
    M.MAVLINK_MSG_ID_HEARTBEAT: heartbeat, M.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status, M.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int, M.MAVLINK_MSG_ID_ATTITUDE: attitude,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int, M.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
}
assert set(ENCODERS) == set(RATES_HZ)


def autopilot_version(emu, mav):
    uid = 0x5058340000000000 | (1 + emu.instance)  # "PX4" and the system id: unique per instance
    return mav.autopilot_version_encode(CAPABILITIES, FLIGHT_SW_VERSION, FLIGHT_SW_VERSION, 0, 0,
                                        [0] * 8, [0] * 8, [0] * 8, 0, 0, uid)


REQUESTABLE = {**ENCODERS, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version}
"""What MAV_CMD_REQUEST_MESSAGE can ask for; anything else is DENIED, as PX4 answers a
message it cannot send."""
