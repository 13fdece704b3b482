"""The wire protocol: every key expression and every message schema (msgpack).

Key space (``<m>`` = mission name, ``<kind>`` = ``ugv`` | ``uav``):

=========================================  ==============  ===============================
key                                        message         from -> to
=========================================  ==============  ===============================
``swarm/<m>/<kind>/<id>/state``            VehicleState    vehicle -> all (rate, default 10 Hz)
``swarm/<m>/<kind>/<id>/goal``             Goal            allocator -> vehicle
``swarm/<m>/<kind>/<id>/status``           Status          vehicle -> allocator, sensors
``swarm/<m>/sensor/<id>/status``           Status          sensor -> allocator (its device)
``swarm/<m>/task/<ugv_id>``                Task            allocator -> that rover's sensor
``swarm/<m>/measurement/<sensor>/<seq>``   Measurement     sensor -> allocator
``swarm/<m>/log/<sensor>/<seq>``           Measurement     sensor's log, queried (``?since=SEQ``)
``swarm/<m>/clock/<role>/<id>``            Control         an agent's start, queried on (re)start
``swarm/<m>/estimate``                     Estimate        allocator -> all
``swarm/<m>/control``                      Control         allocator -> all
``swarm/<m>/alive/<role>/<id>``            (liveliness)    every agent
=========================================  ==============  ===============================

Every message is a msgpack array: ``[SCHEMA_VERSION, type name, field values in the order
of the schema's fields]`` (positional: the field names of a map were 40 % of a 10 Hz state
message's bytes). Decoding is strict: extra or missing values, wrong types, non-finite
numbers and out-of-bounds values raise :class:`swarm.errors.InputError` naming the field.
Positions are in the mission frame (ENU metres, origin at the map's south-west corner),
times on the mission clock (s). See docs/protocol.md.
"""

from __future__ import annotations

import math
import re
from dataclasses import MISSING, asdict, dataclass, fields
from typing import Any

import msgpack

from swarm.errors import InputError
from swarm.sensors import INVALID_CAUSES, MAX_PATH

SCHEMA_VERSION = 4
"""4: positional arrays (3: msgpack maps with field names)."""
MAX_PAYLOAD_BYTES = 4 * 1024 * 1024
MAX_COORD_M = 1e5
MAX_STR = 128
ROLES = ("ugv", "uav", "sensor", "allocator")
VEHICLE_KINDS = ("ugv", "uav")
_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


# -- key expressions ----------------------------------------------------------------
def check_id(value: str, what: str = "id") -> str:
    """Ids and mission names become key chunks: letters, digits, '_' and '-' only."""
    if not isinstance(value, str) or not _ID.match(value):
        raise InputError(f"{what} {value!r}: expected 1-64 characters of letters, digits, '_' or '-'")
    return value


def sensor_id(ugv_id: str) -> str:
    """The id of rover ``ugv_id``'s TDLAS sensor agent."""
    return f"tdlas_{ugv_id}"


class Keys:
    """Builds every key expression of one mission."""

    def __init__(self, mission: str):
        self.root = f"swarm/{check_id(mission, 'mission name')}"

    def state(self, kind: str, vid: str = "*") -> str:
        return f"{self.root}/{kind}/{vid}/state"

    def goal(self, kind: str, vid: str) -> str:
        return f"{self.root}/{kind}/{vid}/goal"

    def status(self, kind: str, vid: str = "*") -> str:
        return f"{self.root}/{kind}/{vid}/status"

    def task(self, ugv_id: str = "*") -> str:
        return f"{self.root}/task/{ugv_id}"

    def measurement(self, sensor: str = "*", seq: int | str = "*") -> str:
        return f"{self.root}/measurement/{sensor}/{seq}"

    def log(self, sensor: str = "*", seq: int | str = "*") -> str:
        """A sensor's durable measurement log (queryable; one reply per record)."""
        return f"{self.root}/log/{sensor}/{seq}"

    def clock(self, role: str = "*", aid: str = "*") -> str:
        """Each agent's view of the mission clock (queryable: its start Control, if any)."""
        return f"{self.root}/clock/{role}/{aid}"

    def estimate(self) -> str:
        return f"{self.root}/estimate"

    def control(self) -> str:
        return f"{self.root}/control"

    def alive(self, role: str = "*", aid: str = "*") -> str:
        return f"{self.root}/alive/{role}/{aid}"

    def alive_all(self) -> str:
        return f"{self.root}/alive/**"


# -- field checks -------------------------------------------------------------------
def _num(v, name, lo=-math.inf, hi=math.inf):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(f"{name}: expected a number, got {type(v).__name__}")
    if not math.isfinite(v):
        raise InputError(f"{name}: expected a finite number, got {v}")
    if not lo <= v <= hi:
        raise InputError(f"{name}: {v} out of range [{lo}, {hi}]")
    return float(v)


def _int(v, name, lo=0, hi=2**53):
    if isinstance(v, bool) or not isinstance(v, int):
        raise InputError(f"{name}: expected an integer, got {type(v).__name__}")
    if not lo <= v <= hi:
        raise InputError(f"{name}: {v} out of range [{lo}, {hi}]")
    return v


def _str(v, name, choices=None):
    if not isinstance(v, str) or len(v) > MAX_STR:
        raise InputError(f"{name}: expected a string of at most {MAX_STR} characters")
    if choices is not None and v not in choices:
        raise InputError(f"{name}: {v!r}, expected one of {', '.join(choices)}")
    return v


def _vid(v, name):
    _str(v, name)
    return check_id(v, name)


def _vec3(v, name):
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise InputError(f"{name}: expected [x, y, z] in metres")
    return tuple(_num(c, f"{name}[{i}]", -MAX_COORD_M, MAX_COORD_M) for i, c in enumerate(v))


def _vec3_list(v, name, most: int):
    if not isinstance(v, (list, tuple)) or len(v) > most:
        raise InputError(f"{name}: expected a list of at most {most} [x, y, z] in metres")
    return tuple(_vec3(p, f"{name}[{i}]") for i, p in enumerate(v))


def _opt(check):
    def f(v, name, *a, **k):
        return None if v is None else check(v, name, *a, **k)
    return f


def _bool(v, name):
    if not isinstance(v, bool):
        raise InputError(f"{name}: expected true or false")
    return v


def _bytes(v, name, max_len=MAX_PAYLOAD_BYTES):
    if not isinstance(v, (bytes, bytearray)) or len(v) > max_len:
        raise InputError(f"{name}: expected binary data of at most {max_len} bytes")
    return bytes(v)


# -- messages -----------------------------------------------------------------------
VEHICLE_MODES = ("idle", "moving", "arrived", "returning", "landed", "unavailable")


@dataclass(frozen=True)
class VehicleState:
    """A vehicle's pose and condition. ``yaw_rad``: ENU heading (0 = east, CCW)."""

    id: str
    kind: str
    time_s: float
    pos_m: tuple[float, float, float]
    yaw_rad: float
    mode: str
    task_id: int | None
    distance_m: float
    battery_s: float | None
    """Remaining flight time (drones), s; None for rovers."""

    CHECKS = {"id": _vid, "kind": lambda v, n: _str(v, n, VEHICLE_KINDS),
              "time_s": lambda v, n: _num(v, n, 0), "pos_m": _vec3,
              "yaw_rad": lambda v, n: _num(v, n, -10, 10),
              "mode": lambda v, n: _str(v, n, VEHICLE_MODES), "task_id": _opt(_int),
              "distance_m": lambda v, n: _num(v, n, 0), "battery_s": _opt(lambda v, n: _num(v, n, -1e6, 1e7))}


@dataclass(frozen=True)
class Goal:
    """Go to ``pos_m``; a drone then faces ``face_m`` (the rover). Measured for ``task_id``.

    ``swap``: a drone instead flies home (``pos_m``), lands, has its battery swapped and
    reports ``swapped``; it takes off again with its next goal."""

    task_id: int
    pos_m: tuple[float, float, float]
    face_m: tuple[float, float, float] | None
    time_s: float
    swap: bool = False

    CHECKS = {"task_id": _int, "pos_m": _vec3, "face_m": _opt(_vec3), "time_s": lambda v, n: _num(v, n, 0),
              "swap": _bool}


STATUS_EVENTS = ("arrived", "failed", "unavailable", "available", "swapped")


@dataclass(frozen=True)
class Status:
    """A vehicle arrived at (within the arrival tolerance of) its goal, or gave it up; or it
    became unavailable (autopilot link lost: it holds, its tasks go elsewhere) or available
    again; or a drone's battery swap is done. ``task_id`` is None when no task is concerned.

    A rover's sensor agent sends ``unavailable`` and ``available`` on its own status key
    (``id``: the sensor's) when its TDLAS device fails (``reason``: why) and reads again:
    the rover is out of the mission meanwhile, as if its own link were lost."""

    id: str
    task_id: int | None
    event: str
    pos_m: tuple[float, float, float]
    time_s: float
    reason: str
    distance_m: float
    """The vehicle's odometer at the event, m: the run's distances count what vehicles report
    here (at arrival), not their periodic states."""

    CHECKS = {"id": _vid, "task_id": _opt(_int), "event": lambda v, n: _str(v, n, STATUS_EVENTS),
              "pos_m": _vec3, "time_s": lambda v, n: _num(v, n, 0), "reason": _str,
              "distance_m": lambda v, n: _num(v, n, 0)}


@dataclass(frozen=True)
class Task:
    """One beam for the sensor of rover ``ugv_id``: measure once both vehicles arrived."""

    task_id: int
    batch_id: int
    ugv_id: str
    uav_id: str
    ugv_goal_m: tuple[float, float, float]
    uav_goal_m: tuple[float, float, float]
    pattern: str
    time_s: float

    CHECKS = {"task_id": _int, "batch_id": _int, "ugv_id": _vid, "uav_id": _vid,
              "ugv_goal_m": _vec3, "uav_goal_m": _vec3, "pattern": _str,
              "time_s": lambda v, n: _num(v, n, 0)}


@dataclass(frozen=True)
class Measurement:
    """A TDLAS reading between the vehicles' poses as they report them; ``valid`` False
    when the reading is invalid, ``cause`` then says why (one of
    ``swarm.sensors.INVALID_CAUSES``; empty for a valid reading)."""

    sensor: str
    seq: int
    task_id: int
    ugv_id: str
    uav_id: str
    ugv_m: tuple[float, float, float]
    uav_m: tuple[float, float, float]
    value: float
    """The TDLAS reading: the methane column along the beam, ppm·m, ambient background included."""
    valid: bool
    time_s: float
    sweep: bool = False
    """A reading taken during the drone's flight (``strategy.sweep``): it adds a beam but
    does not finish the task, whose own reading follows at the goal."""
    cause: str = ""
    """Why the reading is invalid (``swarm.sensors.INVALID_CAUSES``); empty for a valid one."""
    uav_path_m: tuple = ()
    """A sweep reading's drone positions at the device readings it averages, as reported,
    m (at most :data:`swarm.sensors.MAX_PATH`): its beam is the mean of the beams to them. Empty: the one
    beam to ``uav_m``."""

    CHECKS = {"sensor": _vid, "seq": _int, "task_id": _int, "ugv_id": _vid, "uav_id": _vid,
              "ugv_m": _vec3, "uav_m": _vec3, "value": lambda v, n: _num(v, n, -1e9, 1e9),
              "valid": _bool, "time_s": lambda v, n: _num(v, n, 0), "sweep": _bool,
              "cause": lambda v, n: _str(v, n, ("",) + INVALID_CAUSES),
              "uav_path_m": lambda v, n: _vec3_list(v, n, MAX_PATH)}


@dataclass(frozen=True)
class Estimate:
    """The shared reconstruction: ``x`` is float32 little-endian, one per state voxel."""

    beams: int
    time_s: float
    n_state: int
    x: bytes
    plume_error: float | None

    CHECKS = {"beams": _int, "time_s": lambda v, n: _num(v, n, 0), "n_state": lambda v, n: _int(v, n, 1, 10**7),
              "x": _bytes, "plume_error": _opt(lambda v, n: _num(v, n, 0, 1e6))}


CONTROL_COMMANDS = ("start", "stop")


@dataclass(frozen=True)
class Control:
    """Mission control. ``start``: the mission clock reads 0 at wall time ``epoch_s`` and
    runs ``speedup`` times faster than real time. ``stop``: the mission is over."""

    command: str
    epoch_s: float
    speedup: float
    time_s: float

    CHECKS = {"command": lambda v, n: _str(v, n, CONTROL_COMMANDS),
              "epoch_s": lambda v, n: _num(v, n, 0), "speedup": lambda v, n: _num(v, n, 1e-3, 1e4),
              "time_s": lambda v, n: _num(v, n, 0)}


MESSAGES = {cls.__name__: cls for cls in (VehicleState, Goal, Status, Task, Measurement, Estimate, Control)}


def encode(msg) -> bytes:
    """A message as msgpack bytes: ``[SCHEMA_VERSION, type name, *field values]``."""
    values = [list(v) if isinstance(v, tuple) else v for v in asdict(msg).values()]
    return msgpack.packb([SCHEMA_VERSION, type(msg).__name__, *values], use_bin_type=True)


def decode(cls, payload: bytes):
    """Strictly decode ``payload`` as a ``cls`` message; raises InputError naming the field."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise InputError(f"payload of {len(payload)} bytes, expected at most {MAX_PAYLOAD_BYTES}")
    try:
        data = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types
        raise InputError(f"not msgpack ({type(exc).__name__})") from None
    if not isinstance(data, list) or len(data) < 2:
        raise InputError("expected a msgpack array [version, type, fields...]")
    version, kind, given = data[0], data[1], data[2:]
    if isinstance(version, bool) or version != SCHEMA_VERSION:
        raise InputError(f"schema version {version!r}, expected {SCHEMA_VERSION}")
    if kind != cls.__name__:
        raise InputError(f"type {kind!r}, expected {cls.__name__}")
    names = [f.name for f in fields(cls)]
    defaults = {f.name: f.default for f in fields(cls) if f.default is not MISSING}
    if len(given) > len(names):
        raise InputError(f"{cls.__name__}: {len(given)} fields, expected at most {len(names)} "
                         f"({', '.join(names)})")
    values: dict[str, Any] = {}
    for i, name in enumerate(names):
        if i >= len(given):
            if name in defaults:  # a field added since: older senders leave it out
                values[name] = defaults[name]
                continue
            raise InputError(f"{cls.__name__}.{name}: missing")
        values[name] = cls.CHECKS[name](given[i], f"{cls.__name__}.{name}")
    return cls(**values)
