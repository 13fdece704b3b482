"""The TDLAS device driver: a real instrument over a serial line, TCP or UDP, asyncio.

Links: ``serial:DEVICE[:BAUD]`` (a UART, a USB adapter or a pseudo-terminal; raw mode set
with termios, no pyserial needed), ``tcp:HOST:PORT`` (the driver connects, and reconnects
after a drop), ``udp:HOST:PORT`` (the driver listens there for datagrams of one or more
lines). Lines go through a pluggable parser (``swarm.tdlas_line.PARSERS``).

The driver keeps the readings of the last minute with the time the device took them (its
time stamps on our clock), and judges the device's health (:meth:`TdlasDevice.health`): ``silent`` (no valid line for
``timeout_s``, at start or mid-mission), ``garbage`` or ``checksum`` (lines arrive, none
valid for ``timeout_s``), ``saturated`` (only saturated readings for ``timeout_s``, a
stuck device or a plume beyond its range). A beam reading is the mean of the valid
readings the device took over the dwell (:meth:`TdlasDevice.reading`).
"""

from __future__ import annotations

import asyncio
import collections
import logging
import os
import time

from swarm.links import split_link
from swarm.background import stop_and_close
from swarm.errors import InputError
from swarm.tdlas_line import CAUSE_OF_STATUS, MAX_LINE_BYTES, PARSERS, DeviceReading, LineError

log = logging.getLogger("swarm.tdlas")
KEEP_S = 60.0
CLOCK_JUMP_S = 5.0


def parse_link(link: str) -> tuple[str, str, int]:
    """``(kind, where, number)``: ``("tcp", host, port)``, ``("udp", host, port)`` or
    ``("serial", device, baud)`` from ``tcp:HOST:PORT``, ``udp:HOST:PORT`` or
    ``serial:DEVICE[:BAUD]`` (a bare ``/dev/...`` path is a serial device)."""
    if link.startswith("/dev/"):
        link = "serial:" + link
    parsed = split_link(link, ("tcp", "udp", "serial"), 115200, default_host="127.0.0.1")
    if parsed is not None:
        return parsed
    raise InputError(f"TDLAS link {link!r}: expected tcp:HOST:PORT, udp:HOST:PORT or "
                     f"serial:DEVICE[:BAUD] (e.g. serial:/dev/ttyUSB0:115200)")


class TdlasDevice:
    """One TDLAS on ``link``.

    Parameters
    ----------
    link : str
        See :func:`parse_link`.
    parser : str
        A name in ``swarm.tdlas_line.PARSERS``.
    timeout_s : float
        Wall seconds without a valid (or an unsaturated) reading before :meth:`health`
        reports the device unhealthy.
    """

    def __init__(self, link: str, parser: str = "plume-swarm", timeout_s: float = 2.0):
        self.kind, self.where, self.number = parse_link(link)
        if parser not in PARSERS:
            raise InputError(f"TDLAS parser {parser!r}, expected one of {', '.join(PARSERS)}")
        self.link, self.parser, self.timeout_s = link, PARSERS[parser](), timeout_s
        self.readings: collections.deque[tuple[float, DeviceReading]] = collections.deque()
        """(wall time the device took it, reading), the last :data:`KEEP_S` seconds: the
        device's own clock mapped onto ours (:meth:`_taken_at`)."""
        self._offsets: collections.deque[tuple[float, float]] = collections.deque()
        """(arrival, arrival - device stamp) of the last :data:`KEEP_S` seconds, offsets
        increasing: a sliding minimum."""
        self.errors = collections.Counter()
        """Lines rejected, by kind (checksum, garbage)."""
        self._last_line = self._last_valid = self._last_unsaturated = None
        self._started = time.monotonic()
        self._buf = b""
        self._task: asyncio.Task | None = None
        self._closers: list = []

    # -- links ------------------------------------------------------------------------
    async def start(self) -> "TdlasDevice":
        loop = asyncio.get_running_loop()
        self._started = time.monotonic()
        if self.kind == "tcp":
            self._task = loop.create_task(self._tcp())
        elif self.kind == "udp":
            proto = _Datagrams(self._feed)
            transport, _ = await loop.create_datagram_endpoint(lambda: proto, local_addr=(self.where, self.number))
            self._closers.append(transport.close)
        else:
            import termios

            if getattr(termios, f"B{self.number}", None) is None:
                raise InputError(f"TDLAS link serial:{self.where}:{self.number}: not a standard baud rate")
            self._task = loop.create_task(self._serial())
        return self

    async def _serial(self) -> None:
        """Open the serial device, and keep trying while it is not there (a USB adapter not
        plugged in yet): the device is silent meanwhile, as :meth:`health` reports."""
        loop = asyncio.get_running_loop()
        warned = False
        while True:
            try:
                fd = _open_serial(self.where, self.number)
                break
            except OSError as exc:
                if not warned:
                    log.warning("TDLAS %s: cannot open (%s); trying again every second", self.link, exc.strerror)
                    warned = True
                await asyncio.sleep(1.0)
        loop.add_reader(fd, self._serial_ready, fd)
        self._closers += [lambda: loop.remove_reader(fd), lambda: os.close(fd)]

    async def _tcp(self) -> None:
        while True:
            try:
                reader, writer = await asyncio.open_connection(self.where, self.number)
            except OSError:
                await asyncio.sleep(0.2)
                continue
            try:
                while data := await reader.read(4096):
                    self._feed(data)
            except OSError:
                pass
            finally:
                writer.close()
            await asyncio.sleep(0.2)

    def _serial_ready(self, fd: int) -> None:
        try:
            data = os.read(fd, 4096)
        except OSError:  # a pty whose other end closed (EIO): keep listening, report silence
            return
        self._feed(data)

    async def close(self) -> None:
        await stop_and_close(self._task, self._closers)

    # -- lines ------------------------------------------------------------------------
    def _feed(self, data: bytes) -> None:
        self._buf += data
        *lines, self._buf = self._buf.split(b"\n")
        if len(self._buf) > MAX_LINE_BYTES:  # no newline in sight: garbage
            lines.append(self._buf)
            self._buf = b""
        now = time.monotonic()
        for line in lines:
            if line.strip():
                self._line(line, now)
        while self.readings and self.readings[0][0] < now - KEEP_S:
            self.readings.popleft()

    def _line(self, line: bytes, now: float) -> None:
        self._last_line = now
        try:
            r = self.parser.parse(line)
        except LineError as exc:
            self.errors[exc.kind] += 1
            if self.errors[exc.kind] in (1, 10, 100) or self.errors[exc.kind] % 1000 == 0:
                log.warning("TDLAS %s: line rejected (%s, %d so far): %s", self.link, exc.kind,
                            self.errors[exc.kind], exc)
            self._last_error = exc.kind
            return
        self._last_valid = now
        if r.status != "SAT":
            self._last_unsaturated = now
        self.readings.append((self._taken_at(r.time_s, now), r))

    def _taken_at(self, device_s: float, arrived: float) -> float:
        """When the device took a reading, on our clock (``time.monotonic``): its own time
        stamp plus the smallest offset between arrival and stamp over the last minute (the
        least delayed line; over a minute, so that a device clock that drifts is followed).
        Lines that waited in a buffer (this process's event loop held up by a long
        computation) still fall into the dwell in which they were taken. A device clock that
        jumps back (a restart) by more than :data:`CLOCK_JUMP_S` starts anew."""
        offset, q = arrived - device_s, self._offsets
        if q and offset - q[0][1] > CLOCK_JUMP_S:
            q.clear()
        while q and q[-1][1] >= offset:
            q.pop()
        q.append((arrived, offset))
        while q[0][0] < arrived - KEEP_S:
            q.popleft()
        return device_s + q[0][1]

    # -- what the sensor agent asks (agents.sensor.Instrument) ---------------------------
    @property
    def name(self) -> str:
        return self.link

    def read(self, ugv_id: str, uav_id: str, ugv_m, uav_m, time_s: float,
             wall_window: tuple[float, float]):
        """A beam reading for the sensor agent: :meth:`reading` over the dwell's wall
        window, at the poses the vehicles report."""
        value, cause = self.reading(*wall_window)
        return value, cause, ugv_m, uav_m

    def read_window(self, ugv_id: str, uav_id: str, ugv_m, uav_samples_m, uav_mid_m, time_s: float,
                    wall_window: tuple[float, float]):
        """A sweep reading: :meth:`reading` over the sweep window's wall times, reported at
        the rover's pose and the drone's in the window's middle (the lines are of the beam
        the gimbal tracked meanwhile)."""
        value, cause = self.reading(*wall_window)
        return value, cause, tuple(ugv_m), tuple(uav_mid_m)

    def health(self) -> str | None:
        """None if the device is healthy, else why not: ``silent``, ``checksum``,
        ``garbage`` or ``saturated`` (module docstring)."""
        now = time.monotonic()
        since = lambda t: now - (self._started if t is None else max(t, self._started))  # noqa: E731
        if since(self._last_valid) > self.timeout_s:
            if since(self._last_line) > self.timeout_s:
                return "silent"
            return getattr(self, "_last_error", "garbage")
        if since(self._last_unsaturated) > self.timeout_s:
            return "saturated"
        return None

    def describe(self, why: str) -> str:
        """A :meth:`health` answer in words."""
        what = {"silent": "no valid line", "garbage": "only lines that are not readings",
                "checksum": "only lines with a wrong checksum", "saturated": "only saturated readings"}
        return f"{what.get(why, why)} for {self.timeout_s:g} s"

    def reading(self, t0_wall: float, t1_wall: float) -> tuple[float | None, str | None]:
        """The beam reading over wall times [t0, t1] (``time.monotonic``): (mean of the valid
        readings the device took then, ppm·m, None), or (None, cause): a saturated or
        below-range reading among them makes the whole invalid; none at all is
        ``device_silent``; only missed returns, ``no_return``."""
        inside = [r for t, r in self.readings if t0_wall <= t <= t1_wall]
        if not inside:
            return None, "device_silent"
        for status in ("SAT", "LOW", "ERR"):
            if any(r.status == status for r in inside):
                return None, CAUSE_OF_STATUS[status]
        values = [r.value_ppm_m for r in inside if r.status == "OK"]
        if not values:
            return None, "no_return"
        return sum(values) / len(values), None


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, feed):
        self.feed = feed

    def datagram_received(self, data, addr):
        self.feed(data if data.endswith(b"\n") else data + b"\n")


def _open_serial(device: str, baud: int) -> int:
    """A serial device opened raw, non-blocking, at ``baud`` (a standard rate); OSError if
    it cannot be opened."""
    import termios
    import tty

    fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        tty.setraw(fd)
        attrs = termios.tcgetattr(fd)
        attrs[4] = attrs[5] = getattr(termios, f"B{baud}")
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
    except termios.error:
        pass  # not a terminal (a plain file or FIFO): read it as it is
    return fd
