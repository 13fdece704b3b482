"""A TDLAS device emulator (simulation): streams swarm.tdlas_line's format from a simulated
plume, as a real device streams its readings, over TCP, a serial line (a pseudo-terminal
in the tests) or UDP.

It behaves on the wire as a device of its specification does: one line per response time
(``swarm.sensors.SPECS``), each a device reading of ``sim.tdlas.SimTDLAS`` (gain error,
noise floor, quantisation, saturation, below range, missed returns) of the beam between
the poses it was last told about (:meth:`TdlasEmulator.aim`); with no beam aimed, or none
with line of sight, the device sees no return (``NORET``). ``fault`` injects what a real
device does wrong: ``silent`` (never a line), ``stop`` (silent from ``fault_after_s`` on),
``garbage`` (lines of noise), ``checksum`` (a wrong checksum on every line) and
``saturated`` (stuck at SAT).
"""

from __future__ import annotations

import asyncio
import os
import time

import numpy as np

from sim.tdlas import SimTDLAS
from swarm.background import stop_and_close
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
        With ``stop``: wall seconds of normal lines before it goes silent.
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
        self._writers: list = []
        self._closers: list = []
        self._task: asyncio.Task | None = None

    def aim(self, ugv_m, uav_m) -> None:
        """The beam now runs between these poses (m); None, None: aimed at nothing."""
        self.beam = None if ugv_m is None else (np.asarray(ugv_m, float), np.asarray(uav_m, float))

    def line(self, now_s: float) -> bytes:
        """The next line the device sends."""
        if self.fault == "garbage":
            return bytes(self.sensor.rng.integers(33, 127, 24, dtype=np.uint8)) + b"\r\n"
        if self.fault == "saturated":
            return format_line(now_s, None, "SAT")
        value, length = (None, 0.0) if self.beam is None else self.sensor.column(*self.beam)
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
        t0 = time.monotonic()
        while True:
            await asyncio.sleep(self.period_s)
            now = time.monotonic()
            if self.fault == "silent" or (self.fault == "stop" and now - t0 > self.fault_after_s):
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
