"""A TDLAS device emulator (simulation): streams swarm.tdlas_line's format from a simulated
plume, as a real device streams its readings, over TCP, a serial line (a pseudo-terminal
in the tests) or UDP.

It behaves on the wire as a device of its specification does: one line per response time
(``swarm.sensors.SPECS``), each a device reading of ``sim.tdlas.SimTDLAS`` (gain error,
noise floor, quantisation, saturation, below range, missed returns) of the beam between
the poses it was last told about (:meth:`TdlasEmulator.aim`); with no beam aimed, or none
with line of sight, the device sees no return (``NORET``). ``fault`` injects what a real
device does wrong: ``silent`` (never a line), ``stop`` (silent ``fault_after_s`` after it
was first aimed at a beam),
``garbage`` (lines of noise), ``checksum`` (a wrong checksum on every line) and
``saturated`` (stuck at SAT).

On a mission's bus (:class:`BusAim`) it learns the beam as the rover's gimbal would: from
the rover's tasks, its vehicles' arrivals and their state messages (the poses they report);
and the mission clock from its start, for a plume that moves.
:func:`serve_link` opens the link a driver reads (TCP, UDP, a pseudo-terminal or a serial
device); :func:`run_emulator` is ``swarm tdlas``.
"""

from __future__ import annotations

import asyncio
import logging
import os
import time

import numpy as np

from sim.tdlas import SimTDLAS
from swarm import protocol
from swarm.background import Background, stop_and_close
from swarm.errors import InputError
from swarm.links import split_link
from swarm.tdlas_line import format_line

FAULTS = (None, "silent", "stop", "garbage", "checksum", "saturated")


class TdlasEmulator:
    """One emulated device.

    Parameters
    ----------
    sensor : sim.tdlas.SimTDLAS
        The simulated instrument (its spec sets the line rate).
    fault : str or None
        One of :data:`FAULTS`.
    fault_after_s : float
        With ``stop``: wall seconds from its first beam (its first :meth:`aim` at one) to
        its silence.
    speedup : float
        Lines come ``speedup`` times faster than the response time (the runtime's speedup).
    """

    def __init__(self, sensor: SimTDLAS, fault: str | None = None, fault_after_s: float = 1.0,
                 speedup: float = 1.0):
        if fault not in FAULTS:
            raise ValueError(f"fault {fault!r}, expected one of {FAULTS}")
        self.sensor, self.fault, self.fault_after_s = sensor, fault, fault_after_s
        self.period_s = sensor.spec.response_s / speedup
        self.beam: tuple[np.ndarray, np.ndarray] | None = None
        self.lines_sent = 0
        self.first_aimed: float | None = None
        """When it was first aimed at a beam (``time.monotonic``), or None."""
        self.clock: tuple[float, float] | None = None
        """The mission clock, (epoch_s, speedup), once a start was heard: a plume that moves
        is read as it is at that moment."""
        self._writers: list = []
        self._closers: list = []
        self._task: asyncio.Task | None = None

    def mission_s(self) -> float:
        """Mission time now (0 before the start)."""
        if self.clock is None:
            return 0.0
        return max(0.0, (time.time() - self.clock[0]) * self.clock[1])

    def aim(self, ugv_m, uav_m) -> None:
        """The beam now runs between these poses (m); None, None: aimed at nothing."""
        self.beam = None if ugv_m is None else (np.asarray(ugv_m, float), np.asarray(uav_m, float))
        if self.beam is not None and self.first_aimed is None:
            self.first_aimed = time.monotonic()

    def line(self, now_s: float) -> bytes:
        """The next line the device sends."""
        if self.fault == "garbage":
            return bytes(self.sensor.rng.integers(33, 127, 24, dtype=np.uint8)) + b"\r\n"
        if self.fault == "saturated":
            return format_line(now_s, None, "SAT")
        value, length = (None, 0.0) if self.beam is None else self.sensor.column(*self.beam, self.mission_s())
        if value is None:
            out = format_line(now_s, None, "NORET")
        else:
            values, status = self.sensor.device_readings(value, length, 1)
            out = format_line(now_s, float(values[0]) if status[0] == "OK" else None, str(status[0]))
        if self.fault == "checksum":
            out = out[:-4] + (b"00" if out[-4:-2] != b"00" else b"01") + b"\r\n"
        return out

    # -- links ------------------------------------------------------------------------
    async def serve_tcp(self, host: str, port: int) -> int:
        """Accept drivers on ``host:port`` (0: any free port); returns the port."""
        async def client(reader, writer):
            self._writers.append(writer.write)
            try:
                await reader.read()
            finally:
                self._writers.remove(writer.write)
                writer.close()
        server = await asyncio.start_server(client, host, port)
        self._closers.append(server.close)
        self._start()
        return server.sockets[0].getsockname()[1]

    def serve_fd(self, fd: int) -> None:
        """Write lines to a file descriptor (a serial port, or a pty's master end)."""
        self._writers.append(lambda data: os.write(fd, data))
        self._start()

    async def serve_udp(self, host: str, port: int) -> None:
        """Send each line as a datagram to ``host:port``."""
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol, remote_addr=(host, port))
        self._writers.append(transport.sendto)
        self._closers.append(transport.close)
        self._start()

    def _start(self) -> None:
        if self._task is None:
            self._task = asyncio.get_running_loop().create_task(self._stream())

    async def _stream(self) -> None:
        while True:
            await asyncio.sleep(self.period_s)
            now = time.monotonic()
            stopped = self.first_aimed is not None and now - self.first_aimed > self.fault_after_s
            if self.fault == "silent" or (self.fault == "stop" and stopped):
                continue
            data = self.line(time.time())
            for write in list(self._writers):
                try:
                    write(data)
                except OSError:
                    pass
            self.lines_sent += 1

    async def close(self) -> None:
        await stop_and_close(self._task, self._closers)


def _open_device(device: str) -> int:
    """A serial device opened raw for writing (the emulator's end of a serial line)."""
    import termios
    import tty

    try:
        fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    except OSError as exc:
        raise InputError(f"--link serial:{device}: cannot open ({exc.strerror})") from None
    try:
        tty.setraw(fd)
    except termios.error:
        pass  # a plain file or FIFO
    return fd


async def serve_link(emu: TdlasEmulator, link: str) -> tuple[str, list[int]]:
    """Serve ``emu``'s lines on ``link``; returns the link a driver opens to read them
    (``agents.drivers.tdlas.parse_link``) and the file descriptors to close afterwards.

    ``tcp:HOST:PORT``: listen there (port 0: a free one); ``udp:HOST:PORT``: send datagrams
    there; ``pty``: a new pseudo-terminal, the driver opens its other end; ``serial:DEVICE``:
    write to that device (one end of a serial line)."""
    if link == "pty":
        import pty

        master, slave = pty.openpty()
        emu.serve_fd(master)
        return f"serial:{os.ttyname(slave)}:115200", [master, slave]
    kind, _, rest = link.partition(":")
    if kind == "tcp" and rest.endswith(":0"):  # any free port
        port = await emu.serve_tcp(rest[:-2] or "127.0.0.1", 0)
        return f"tcp:{rest[:-2] or '127.0.0.1'}:{port}", []
    parsed = split_link(link, ("tcp", "udp", "serial"), 115200, default_host="127.0.0.1")
    if parsed is None:
        raise InputError(f"--link {link!r}: expected tcp:HOST:PORT (listen; port 0: any), udp:HOST:PORT "
                         f"(send to), pty (a new pseudo-terminal) or serial:DEVICE[:BAUD]")
    kind, where, number = parsed
    try:
        if kind == "tcp":
            await emu.serve_tcp(where, number)
            return link, []
        if kind == "udp":
            await emu.serve_udp(where, number)
            return link, []
    except OSError as exc:
        raise InputError(f"--link {link}: {exc.strerror}") from None
    fd = _open_device(where)
    emu.serve_fd(fd)
    return link, [fd]


class BusAim:
    """Aims an emulator as rover ``ugv_id``'s gimbal would, from the mission's bus: at the
    drone of the rover's task once the rover has reported its arrival for it (the drone may
    still fly: the gimbal tracks it, for sweeps), at the poses their state messages give
    (updated as they come); at nothing once that task's own reading is published (the gimbal
    moves on), so no line of a past beam is sent in the next one's dwell.

    Parameters
    ----------
    emu : TdlasEmulator
    bus : swarm.bus.Bus
    keys : swarm.protocol.Keys
    ugv_id : str
    """

    def __init__(self, emu: TdlasEmulator, bus, keys: protocol.Keys, ugv_id: str):
        self.emu, self.bus, self.keys, self.ugv_id = emu, bus, keys, ugv_id
        self.sensor = protocol.sensor_id(ugv_id)
        self.tasks: dict[int, str] = {}
        """Task id -> its drone."""
        self.poses: dict[str, tuple] = {}
        self.current: int | None = None
        self.background = Background(logging.getLogger("swarm.tdlas_emulator"))
        self._inboxes: list = []

    def start(self) -> "BusAim":
        k = self.keys
        for key, cls, handler in ((k.task(self.ugv_id), protocol.Task, self._task),
                                  (k.status("ugv", self.ugv_id), protocol.Status, self._status),
                                  (k.status("uav"), protocol.Status, self._status),
                                  (k.state("ugv", self.ugv_id), protocol.VehicleState, self._state),
                                  (k.state("uav"), protocol.VehicleState, self._state),
                                  (k.measurement(self.sensor), protocol.Measurement, self._measured),
                                  (k.control(), protocol.Control, self._control)):
            inbox = self.bus.subscribe(key)
            self._inboxes.append(inbox)
            self.background.start(self._pump(inbox, cls, handler), f"aim: {key}")
        return self

    async def _pump(self, inbox, cls, handler) -> None:
        while True:
            for _, payload, _ in await inbox.batch():
                try:
                    handler(protocol.decode(cls, payload))
                except InputError:
                    continue  # not the emulator's to judge: the agents count bad messages

    def _aim(self) -> None:
        uav = self.tasks.get(self.current) if self.current is not None else None
        if uav is None or self.ugv_id not in self.poses or uav not in self.poses:
            self.emu.aim(None, None)
        else:
            self.emu.aim(self.poses[self.ugv_id], self.poses[uav])

    def _task(self, t: protocol.Task) -> None:
        self.tasks[t.task_id] = t.uav_id

    def _status(self, st: protocol.Status) -> None:
        if st.event != "arrived" or st.task_id not in self.tasks:
            return
        self.poses.setdefault(st.id, st.pos_m)
        if st.id == self.ugv_id:
            # the rover stands: the gimbal tracks the task's drone, flying or arrived (sweeps)
            self.current = st.task_id
        if st.task_id == self.current:
            self._aim()

    def _state(self, s: protocol.VehicleState) -> None:
        self.poses[s.id] = s.pos_m
        if self.current is not None and s.id in (self.ugv_id, self.tasks.get(self.current)):
            self._aim()

    def _control(self, c: protocol.Control) -> None:
        if c.command == "start":
            self.emu.clock = (c.epoch_s, c.speedup)

    def _measured(self, m: protocol.Measurement) -> None:
        if m.sweep:
            return   # the task's own reading, at the goal, is still to come
        if m.task_id == self.current:
            self.current = None
            self._aim()
        self.tasks.pop(m.task_id, None)

    async def close(self) -> None:
        await self.background.cancel()
        self.bus.undeclare(*(i.subscriber for i in self._inboxes))


async def run_emulator(sensor: SimTDLAS, ugv_id: str, link: str, bus, keys: protocol.Keys,
                       speedup: float, stop: asyncio.Event, fault: str | None = None,
                       fault_after_s: float = 1.0, on_ready=None) -> int:
    """``swarm tdlas``: emulate rover ``ugv_id``'s device on ``link`` (:func:`serve_link`),
    aimed from the mission's bus (:class:`BusAim`), until ``stop``; ``on_ready(driver_link)``
    once it serves. Returns the number of lines sent."""
    emu = TdlasEmulator(sensor, fault, fault_after_s, speedup)
    aim = BusAim(emu, bus, keys, ugv_id).start()
    fds: list[int] = []
    try:
        driver_link, fds = await serve_link(emu, link)
        if on_ready is not None:
            on_ready(driver_link)
        await aim.background.until(stop)  # a crash of its aim ends it, logged
        return emu.lines_sent
    finally:
        await aim.close()
        await emu.close()
        for fd in fds:
            try:
                os.close(fd)
            except OSError:
                pass
