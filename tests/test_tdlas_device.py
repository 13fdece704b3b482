"""The TDLAS device driver (agents/drivers/tdlas.py) against the device emulator
(sim/tdlas_device.py) over a pseudo-terminal, TCP and UDP, with every failure."""

import asyncio
import os
import pty
import socket
import time

import numpy as np
import pytest

from agents.drivers.tdlas import TdlasDevice, parse_link
from sim.tdlas import SimTDLAS
from sim.tdlas_device import TdlasEmulator
from swarm.build import build, load_truth
from swarm.config import load_mission_config
from swarm.errors import InputError
from swarm.tdlas_line import LineError, PlumeSwarmParser, format_line
from tests.conftest import THESIS

UGV, UAV = np.array([2.5, 10.5, 0.5]), np.array([17.5, 10.5, 9.5])


@pytest.fixture(scope="module")
def sensor_args():
    setup = build(load_mission_config(None, list(THESIS)))
    return setup.world, load_truth(setup)


def emulator(sensor_args, fault=None, spec="u10", **kw):
    world, truth = sensor_args
    s = SimTDLAS(world, truth, "bresenham", "matched", 100.0, 0.0, np.random.default_rng(0), spec, 1.9)
    emu = TdlasEmulator(s, fault, **kw)
    emu.aim(UGV, UAV)
    return emu


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_line_format_round_trips_and_rejects_bad_lines():
    p = PlumeSwarmParser()
    r = p.parse(format_line(12.345, 8813.0).rstrip())
    assert (r.time_s, r.value_ppm_m, r.status) == (12.345, 8813.0, "OK")
    assert p.parse(format_line(1.0, None, "SAT")).value_ppm_m is None
    good = format_line(1.0, 5.0)
    with pytest.raises(LineError) as e:
        p.parse(good.replace(b"5.0", b"6.0"))
    assert e.value.kind == "checksum"
    for bad in (b"hello", b"$GPGGA,1,2*00", b"$TDLAS,x,5.0,OK*" + b"%02X" % 0):
        with pytest.raises(LineError):
            p.parse(bad)
    with pytest.raises(InputError, match="expected tcp:HOST:PORT"):
        parse_link("bluetooth:xx")


async def _run(emu, link_of, fault_wait_s=1.2, window_s=0.5):
    """Start the emulator and the driver; return (reading over a window, health after a
    wait of fault_wait_s)."""
    link = await link_of(emu)
    dev = await TdlasDevice(link, timeout_s=0.6).start()
    try:
        await asyncio.sleep(0.3)
        t0 = time.monotonic()
        await asyncio.sleep(window_s)
        reading = dev.reading(t0, time.monotonic())
        await asyncio.sleep(fault_wait_s)
        return reading, dev.health(), dev
    finally:
        await dev.close()
        await emu.close()


async def _tcp(emu):
    port = await emu.serve_tcp("127.0.0.1", 0)
    return f"tcp:127.0.0.1:{port}"


def _pty_link():
    async def link_of(emu):
        master, slave = pty.openpty()
        emu.serve_fd(master)
        return f"serial:{os.ttyname(slave)}:115200"
    return link_of


async def _udp(emu):
    port = free_port()
    await emu.serve_udp("127.0.0.1", port)
    return f"udp:127.0.0.1:{port}"


@pytest.mark.parametrize("link", ["tcp", "pty", "udp"])
def test_the_driver_reads_the_device_over_each_link(sensor_args, link):
    emu = emulator(sensor_args)
    link_of = {"tcp": _tcp, "pty": _pty_link(), "udp": _udp}[link]
    (value, cause), health, dev = asyncio.run(_run(emu, link_of, fault_wait_s=0.0))
    true, _ = emu.sensor.column(UGV, UAV)
    assert cause is None and health is None
    assert value == pytest.approx(emu.sensor.gain * true, abs=3.0)  # u10: 20 readings of ±1 ppm·m
    assert len(dev.readings) > 10 and not dev.errors


@pytest.mark.parametrize("link", ["tcp", "pty"])
@pytest.mark.parametrize("fault, health, cause", [
    ("silent", "silent", "device_silent"),
    ("garbage", "garbage", "device_silent"),
    ("checksum", "checksum", "device_silent"),
    ("saturated", "saturated", "saturated"),
])
def test_every_failure_is_reported(sensor_args, link, fault, health, cause):
    emu = emulator(sensor_args, fault)
    link_of = _tcp if link == "tcp" else _pty_link()
    (value, got_cause), got_health, dev = asyncio.run(_run(emu, link_of))
    assert value is None and got_cause == cause and got_health == health
    if fault in ("garbage", "checksum"):
        assert dev.errors[fault] > 5


@pytest.mark.parametrize("link", ["tcp", "pty"])
def test_a_device_that_goes_silent_mid_mission_is_reported(sensor_args, link):
    emu = emulator(sensor_args, "stop", fault_after_s=0.9)
    link_of = _tcp if link == "tcp" else _pty_link()
    (value, cause), health, _ = asyncio.run(_run(emu, link_of, fault_wait_s=1.5))
    assert cause is None and value > 0          # healthy at first
    assert health == "silent"                   # then silent


def test_a_beam_without_return_reads_no_return(sensor_args):
    emu = emulator(sensor_args)
    emu.aim(None, None)
    (value, cause), health, _ = asyncio.run(_run(emu, _tcp, fault_wait_s=0.0))
    assert (value, cause) == (None, "no_return") and health is None


def test_lines_held_in_a_buffer_count_in_the_dwell_the_device_took_them():
    """The event loop is held up (as a planner's computation in the same process holds it)
    while the device sends: the lines are read late, but by their time stamps they belong
    to the dwell in which they were taken."""
    async def main():
        master, slave = pty.openpty()
        dev = await TdlasDevice(f"serial:{os.ttyname(slave)}:115200").start()
        try:
            await asyncio.sleep(0.1)
            # read at once: the clock offset, the least delayed of five (on a loaded machine
            # one line read 40 ms late shifted the window by as much)
            for _ in range(5):
                os.write(master, format_line(time.time(), 100.0))
                await asyncio.sleep(0.05)
            t0 = time.monotonic()
            for v in (10.0, 20.0, 30.0):  # the loop is blocked: nothing is read meanwhile
                time.sleep(0.02)
                os.write(master, format_line(time.time(), v))
            time.sleep(0.02)
            t1 = time.monotonic()
            await asyncio.sleep(0.1)  # now they arrive, after the window
            return dev.reading(t0, t1)
        finally:
            await dev.close()
            os.close(master)
            os.close(slave)

    value, cause = asyncio.run(main())
    assert cause is None and value == pytest.approx(20.0)
