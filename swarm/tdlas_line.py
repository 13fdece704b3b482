"""The TDLAS line format: the facts a device driver and the device emulator share.

A real driver never imports its emulator; both import this leaf module. One line per
device reading, ASCII, NMEA 0183 style (a ``$`` talker sentence, fields separated by commas,
``*`` and two hex digits of the XOR of every byte between ``$`` and ``*``, CR LF)::

    $TDLAS,<time_ms>,<ppm_m>,<status>*<checksum>\r\n
    $TDLAS,1734300000123,8813,OK*4B

* ``time_ms``: the device's clock, integer milliseconds (any epoch; only differences count);
* ``ppm_m``: the methane column, ppm·m, a decimal number; empty unless ``status`` is OK;
* ``status``: ``OK``; ``SAT`` (saturated: above the range, no value); ``LOW`` (below the
  range); ``NORET`` (no return from the reflector); ``ERR`` (a device fault).

Devices differ: :class:`LineParser` is the interface a parser for another format
implements (docs/deploy.md, "Wiring a TDLAS"); :data:`PARSERS` names those known.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

TALKER = "TDLAS"
STATUSES = ("OK", "SAT", "LOW", "NORET", "ERR")
CAUSE_OF_STATUS = {"SAT": "saturated", "LOW": "below_range", "NORET": "no_return", "ERR": "device_error"}
"""A device status -> the reading's invalid cause (swarm.sensors.INVALID_CAUSES)."""
MAX_LINE_BYTES = 128


class LineError(ValueError):
    """A line that is not a reading: ``kind`` is ``checksum`` or ``garbage``."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class DeviceReading:
    """One device reading: its clock (s), the column (ppm·m, None unless OK), its status."""

    time_s: float
    value_ppm_m: float | None
    status: str


def checksum(body: bytes) -> int:
    """XOR of the bytes between ``$`` and ``*`` (NMEA 0183)."""
    c = 0
    for b in body:
        c ^= b
    return c


def format_line(time_s: float, value_ppm_m: float | None, status: str = "OK") -> bytes:
    """One line of the format (module docstring); the value is written with 1 decimal."""
    if status not in STATUSES:
        raise ValueError(f"status {status!r}, expected one of {', '.join(STATUSES)}")
    value = f"{value_ppm_m:.1f}" if status == "OK" else ""
    body = f"{TALKER},{int(round(time_s * 1000))},{value},{status}".encode()
    return b"$" + body + b"*%02X\r\n" % checksum(body)


class LineParser(Protocol):
    """What the device driver needs of a parser: one line (bytes, without CR LF) in, one
    :class:`DeviceReading` out, or :class:`LineError`."""

    def parse(self, line: bytes) -> DeviceReading: ...


class PlumeSwarmParser:
    """Parser of this module's format."""

    def parse(self, line: bytes) -> DeviceReading:
        line = line.strip()
        if len(line) > MAX_LINE_BYTES or not line.startswith(b"$") or line[-3:-2] != b"*":
            raise LineError("garbage", f"not a ${TALKER} sentence: {line[:40]!r}")
        body, given = line[1:-3], line[-2:]
        try:
            want = int(given, 16)
        except ValueError:
            raise LineError("garbage", f"checksum {given!r} is not hex") from None
        if checksum(body) != want:
            raise LineError("checksum", f"checksum {given.decode(errors='replace')}, computed {checksum(body):02X}")
        parts = body.decode("ascii", errors="replace").split(",")
        if len(parts) != 4 or parts[0] != TALKER or parts[3] not in STATUSES:
            raise LineError("garbage", f"expected {TALKER},time_ms,ppm_m,status: {body[:40]!r}")
        try:
            t = int(parts[1]) / 1000.0
            value = float(parts[2]) if parts[3] == "OK" else None
        except ValueError:
            raise LineError("garbage", f"time or value not a number: {body[:40]!r}") from None
        if value is not None and not math.isfinite(value):
            raise LineError("garbage", f"value not finite: {body[:40]!r}")
        return DeviceReading(t, value, parts[3])


PARSERS = {"plume-swarm": PlumeSwarmParser}
"""Parser name (``swarm agent sensor --parser``) -> its class."""
