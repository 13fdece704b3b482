"""The PX4 parameters the autopilot emulator serves: names, types, defaults and wire form.

Decides which parameters a ground station or the companion sees, with PX4's names, types
and defaults, which of them the emulator models (a set value changes how the vehicle
behaves), and how a value looks inside PARAM_VALUE / PARAM_SET.

Defaults are PX4's, from its parameter definitions: ``commander_params.yaml``
(COM_*, NAV_DLL_ACT, NAV_RCL_ACT), ``navigator/mission_params.yaml`` (MIS_TAKEOFF_ALT),
``navigator/rtl_params.yaml`` (RTL_RETURN_ALT), ``navigator/geofence_params.yaml``
(GF_ACTION), ``mc_pos_control/multicopter_position_control_limits_params.yaml`` and
``multicopter_autonomous_params.yaml`` (MPC_*), ``lib/battery/battery_params_common.c``
(BAT_*_THR, fractions, not percent), ``mavlink/mavlink_params.yaml`` (MAV_*). As a PX4
airframe file does, the emulator's own vehicle settings (speed, take-off height, timers,
failsafe) override some defaults: see :func:`airframe_values`.

Wire form (PX4 ``mavlink_parameters.cpp``): a float parameter travels as its float value
with type MAV_PARAM_TYPE_REAL32; an int32 parameter travels as its four bytes copied into
the float field ("bytewise" encoding, AUTOPILOT_VERSION capability
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), type MAV_PARAM_TYPE_INT32. The list is
sorted by name, as PX4's parameter table is; PARAM_REQUEST_LIST is answered with the
``_HASH_CHECK`` pseudo-parameter first (index -1, type UINT32), then every parameter.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass

INT32, UINT32, REAL32 = 6, 7, 9
"""MAV_PARAM_TYPE values PX4 uses (MAVLINK_TYPE_INT32_T, ..._UINT32_T, ..._FLOAT)."""
HASH_CHECK = "_HASH_CHECK"


@dataclass(frozen=True)
class Param:
    """One PX4 parameter.

    Attributes
    ----------
    name : str
    kind : int
        INT32 or REAL32 (booleans and enums are INT32 in PX4).
    default : float
        PX4's default.
    models : str or None
        What setting it changes in the emulator; None: served, not modelled.
    quad_only : bool
        Only a multicopter has it (a PX4 rover build has no multicopter position control).
    """

    name: str
    kind: int
    default: float
    models: str | None = None
    quad_only: bool = False


PARAMS = (
    Param("BAT_CRIT_THR", REAL32, 0.07, "critical battery level: COM_LOW_BAT_ACT acts on it"),
    Param("BAT_EMERGEN_THR", REAL32, 0.05, "emergency battery level: COM_LOW_BAT_ACT acts on it"),
    Param("BAT_LOW_THR", REAL32, 0.15, "low battery level: a warning"),
    Param("COM_DISARM_LAND", REAL32, 2.0, "disarm this long after a landing (<= 0: never)"),
    Param("COM_DISARM_PRFLT", REAL32, 10.0, "disarm this long after arming without take-off (<= 0: never)"),
    Param("COM_DL_LOSS_T", INT32, 10),
    Param("COM_LOW_BAT_ACT", INT32, 0, "battery failsafe: 0 warn, 2 land, 3 return at critical, land at emergency"),
    Param("COM_OBL_RC_ACT", INT32, 0,
          "offboard loss action: 0-2 and 5 hold (no sticks here), 3 return, 4 land, 6-7 motors off"),
    Param("COM_OF_LOSS_T", REAL32, 1.0, "offboard setpoint stream timeout"),
    Param("COM_RC_IN_MODE", INT32, 3),
    Param("GF_ACTION", INT32, 2),
    Param("MAV_COMP_ID", INT32, 1),
    Param("MAV_SYS_ID", INT32, 1),
    Param("MAV_TYPE", INT32, 0),
    Param("MIS_TAKEOFF_ALT", REAL32, 2.5, "take-off height above ground when NAV_TAKEOFF names none lower"),
    Param("MPC_ACC_HOR", REAL32, 3.0, "acceleration limit", quad_only=True),
    Param("MPC_XY_CRUISE", REAL32, 5.0, quad_only=True),
    Param("MPC_XY_VEL_MAX", REAL32, 12.0, "horizontal speed limit", quad_only=True),
    Param("MPC_YAWRAUTO_MAX", REAL32, 60.0, "yaw rate limit", quad_only=True),
    Param("MPC_Z_VEL_MAX_DN", REAL32, 1.5, "descent speed limit", quad_only=True),
    Param("MPC_Z_VEL_MAX_UP", REAL32, 3.0, "climb speed limit", quad_only=True),
    Param("NAV_DLL_ACT", INT32, 0),
    Param("NAV_RCL_ACT", INT32, 2),
    Param("RTL_RETURN_ALT", REAL32, 60.0, "return altitude above home"),
    Param("SYS_AUTOSTART", INT32, 0),
)
BY_NAME = {p.name: p for p in PARAMS}
assert [p.name for p in PARAMS] == sorted(BY_NAME), "PX4 lists parameters sorted by name"

OBL_HOLD, OBL_RETURN, OBL_LAND = 5, 3, 4
"""COM_OBL_RC_ACT values the emulator's ``failsafe`` setting stands for."""
LOW_BAT_RETURN_LAND = 3
AIRFRAME_QUAD, AIRFRAME_ROVER = 10040, 10048
"""SYS_AUTOSTART of PX4's SITL airframes sihsim_quadx and sihsim_rover_differential."""


def airframe_values(*, instance: int, vehicle: str, failsafe: str, speed_mps: float, accel_mps2: float,
                    yaw_rate_dps: float, offboard_loss_s: float, auto_disarm_s: float, takeoff_alt_m: float,
                    rtl_alt_m: float) -> dict[str, float]:
    """What the emulator's settings make of PX4's defaults, as an airframe file would.

    SITL sets MAV_SYS_ID to 1 + instance. One speed limits the point-mass model in every
    direction, so MPC_XY_VEL_MAX and both vertical limits start at ``speed_mps``. The
    battery failsafe acts (COM_LOW_BAT_ACT 3: return at critical, land at emergency).
    """
    out = {"MAV_SYS_ID": 1 + instance, "SYS_AUTOSTART": AIRFRAME_QUAD if vehicle == "quad" else AIRFRAME_ROVER,
           "MAV_TYPE": 2 if vehicle == "quad" else 10, "COM_OBL_RC_ACT": OBL_RETURN if failsafe == "rtl" else OBL_HOLD,
           "COM_LOW_BAT_ACT": LOW_BAT_RETURN_LAND, "COM_OF_LOSS_T": offboard_loss_s,
           "COM_DISARM_PRFLT": auto_disarm_s, "MIS_TAKEOFF_ALT": takeoff_alt_m, "RTL_RETURN_ALT": rtl_alt_m}
    if vehicle == "quad":
        out.update(MPC_XY_VEL_MAX=speed_mps, MPC_Z_VEL_MAX_UP=speed_mps, MPC_Z_VEL_MAX_DN=speed_mps,
                   MPC_ACC_HOR=accel_mps2, MPC_YAWRAUTO_MAX=yaw_rate_dps)
    return out


def int_to_wire(value: int) -> float:
    """The float whose bytes are ``value``'s (PX4's bytewise encoding of an int32)."""
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def wire_to_int(value: float) -> int:
    """The int32 whose bytes a bytewise-encoded float carries."""
    return struct.unpack("<i", struct.pack("<f", value))[0]


class Parameters:
    """The parameter values of one emulated vehicle.

    Parameters
    ----------
    vehicle : {"quad", "rover"}
        A rover has no MPC_* parameters.
    values : dict
        Values that replace PX4's defaults (see :func:`airframe_values`).
    """

    def __init__(self, vehicle: str, values: dict[str, float]):
        self.params = tuple(p for p in PARAMS if vehicle == "quad" or not p.quad_only)
        self._index = {p.name: i for i, p in enumerate(self.params)}
        self._values = {p.name: p.default for p in self.params}
        for name, value in values.items():
            if name in self._values:
                self._values[name] = self._normal(self.params[self._index[name]], value)

    @staticmethod
    def _normal(p: Param, value: float):
        # a float parameter holds what a float32 holds: the value reads back as it was set
        return int(value) if p.kind == INT32 else struct.unpack("<f", struct.pack("<f", float(value)))[0]

    def __len__(self) -> int:
        return len(self.params)

    def __getitem__(self, name: str):
        return self._values[name]

    def __contains__(self, name: str) -> bool:
        return name in self._values

    def index(self, name: str) -> int:
        return self._index[name]

    def set(self, name: str, wire_value: float, wire_type: int) -> Param | None:
        """Apply a PARAM_SET; returns the parameter, or None if it is unknown or the
        type does not match (PX4 ignores a mismatched set; nothing changes).

        PX4 stores what it is sent, unchecked against the documented range; so does the
        emulator (its model reads values through limits of its own, see sim.autopilot)."""
        if name not in self._index:
            return None
        p = self.params[self._index[name]]
        if wire_type != p.kind:
            return None
        self._values[name] = wire_to_int(wire_value) if p.kind == INT32 else self._normal(p, wire_value)
        return p

    def wire(self, name: str) -> tuple[float, int]:
        """(param_value, param_type) of PARAM_VALUE for ``name``."""
        p = self.params[self._index[name]]
        v = self._values[name]
        return (int_to_wire(v), INT32) if p.kind == INT32 else (float(v), REAL32)

    def hash(self) -> int:
        """A 32-bit digest of every name and value (what PX4's ``_HASH_CHECK`` carries: a
        ground station with a cached copy of that hash may skip the download)."""
        crc = 0
        for p in self.params:
            value, _ = self.wire(p.name)
            crc = zlib.crc32(p.name.encode() + struct.pack("<f", value), crc)
        # never a signalling-NaN bit pattern: a float32 round trip through Python would
        # quieten it and the digest would arrive changed
        if (crc >> 23) & 0xFF == 0xFF and not crc & 0x400000 and crc & 0x3FFFFF:
            crc |= 0x400000
        return crc

    def hash_wire(self) -> float:
        return struct.unpack("<f", struct.pack("<I", self.hash()))[0]


def finite_or(value: float, fallback: float) -> float:
    """``value`` if it is a finite number, else ``fallback`` (for model limits)."""
    return value if isinstance(value, (int, float)) and math.isfinite(value) else fallback
