"""The MAVLink driver against the PX4 emulator, over real UDP on loopback."""

import asyncio
import math
import os
import random
import time

import numpy as np
import pytest

from agents.drivers.mavlink import MavlinkDriver, MavlinkError
from sim.autopilot import Px4Emulator
from swarm.autopilot_modes import MAIN_AUTO, SUB_LAND, px4_mode_of

# autopilot instances 160-199 (MAVLink UDP 14700-14779): one worker runs the tests in this block
# of instances, one at a time (tests/conftest.py); they wait for autopilot timers and rates
pytestmark = [pytest.mark.xdist_group("mavlink-160-199"), pytest.mark.wall_clock(nice=5)]


async def test_drone_connects_takes_off_goes_to_enu_goals_and_lands():
    i = random.randint(160, 199)
    emu = await Px4Emulator(i).start()
    home = (1.5, 1.5, 0.0)
    d = MavlinkDriver(14540 + i, home, hover_m=1.5)
    try:
        await d.connect()
        assert d.autopilot == "px4"
        await d.arm_takeoff()
        assert d.airborne and abs(d.pose().z_m - 1.5) < 0.3
        await d.go_to((4.5, 2.5, 3.5), face_m=(4.5, 10.0, 0.5), tolerance_m=0.2)
        p = d.pose()
        # ENU goal (4.5, 2.5, 3.5) about home (1.5, 1.5): north 1, east 3, down -3.5
        assert abs(p.x_m - 4.5) < 0.25 and abs(p.y_m - 2.5) < 0.25 and abs(p.z_m - 3.5) < 0.25
        assert abs(emu.pos[0] - 1.0) < 0.25 and abs(emu.pos[1] - 3.0) < 0.25
        assert d.battery_s() is not None and d.distance_m() > 3.0
        await d.land()
        assert px4_mode_of(d.heartbeat.custom_mode) == (MAIN_AUTO, SUB_LAND)
    finally:
        await d.close()
        await emu.stop()


async def test_two_sorties_in_a_row_as_a_drone_that_lands_to_swap_its_battery_flies_them():
    i = random.randint(160, 199)
    emu = await Px4Emulator(i, speedup=4).start()
    home = (1.5, 1.5, 0.0)
    d = MavlinkDriver(14540 + i, home, hover_m=1.5)
    try:
        await d.connect()
        for goal in ((4.5, 2.5, 3.5), (2.5, 4.5, 2.5)):
            await d.arm_takeoff()
            assert d.airborne and abs(d.pose().z_m - 1.5) < 0.3
            await d.go_to(goal, tolerance_m=0.2)
            assert math.dist(d.pose().pos_m, goal) < 0.25
            await d.land()
            assert not d.airborne and not d._armed() and abs(d.pose().z_m) < 0.1
        assert emu.background.crashed is None
    finally:
        await d.close()
        await emu.stop()


async def test_setpoint_stream_keeps_10_hz_while_the_loop_is_busy():
    i = random.randint(160, 199)
    emu = await Px4Emulator(i).start()
    d = MavlinkDriver(14540 + i, (0.0, 0.0, 0.0))
    try:
        await d.connect()
        start, t0 = d.stream_sent, time.monotonic()
        end = t0 + 2.0
        while time.monotonic() < end:  # a busy loop: 40 ms of blocking work every 50 ms
            time.sleep(0.04)
            await asyncio.sleep(0.01)
        rate = (d.stream_sent - start) / (time.monotonic() - t0)
        assert rate >= 10.0, rate
    finally:
        await d.close()
        await emu.stop()


async def test_a_silent_autopilot_is_a_clear_error():
    i = random.randint(160, 199)
    d = MavlinkDriver(14540 + i, (0.0, 0.0, 0.0), timeout_s=1.0)
    try:
        with pytest.raises(MavlinkError, match="no autopilot HEARTBEAT"):
            await d.connect()
    finally:
        await d.close()


async def test_battery_drains_in_flight_px4s_failsafe_lands_it_and_the_ground_crew_swaps_it():
    i = random.randint(160, 199)
    emu = await Px4Emulator(i, speedup=20, flight_time_s=60, swap_s=10).start()
    d = MavlinkDriver(14540 + i, (0.0, 0.0, 0.0), hover_m=1.5, flight_time_s=60, swap_timeout_s=10)
    try:
        await d.connect()
        await d.arm_takeoff()
        # 20 vehicle seconds per wall second drain 20 s of flight time a second: the slope
        # fitted over 1.5 s of telemetry, each value taken when it arrives (the difference
        # of two readings 1 s apart was off by 2 s whenever one of them came 0.1 s late,
        # as it does on a loaded machine)
        samples = []
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            b = d.battery_s()
            if not samples or b != samples[-1][1]:
                samples.append((time.monotonic(), b))
            await asyncio.sleep(0.01)
        t, b = np.array(samples).T
        drain = -np.polyfit(t, b, 1)[0]
        assert len(samples) >= 5 and abs(drain - 20) <= 2.0, (drain, samples)
        modes = set()
        for _ in range(400):  # hovering on: PX4's battery failsafe returns and lands it
            modes.add(px4_mode_of(d.heartbeat.custom_mode))
            if not d._armed():
                break
            await asyncio.sleep(0.02)
        assert not d._armed() and emu.landed
        assert {(MAIN_AUTO, 5), (MAIN_AUTO, SUB_LAND)} & modes  # RTL at 7 %, land at 5 %
        assert d.battery_s() < 0.1 * 60
        d.airborne = False
        await d.swap_battery()  # the emulator's ground crew: 10 vehicle seconds on the pad
        assert d.battery_s() >= 0.95 * 60
    finally:
        await d.close()
        await emu.stop()


async def test_a_refused_offboard_switch_is_retried_with_backoff_until_accepted():
    i = random.randint(160, 199)
    emu = await Px4Emulator(i, reject_offboard=2).start()
    d = MavlinkDriver(14540 + i, (0.0, 0.0, 0.0), hover_m=1.5)
    try:
        await d.connect()
        t0 = time.monotonic()
        await d.arm_takeoff()
        switches = [r for c, r in emu.commands if c == 176]  # MAV_CMD_DO_SET_MODE
        assert switches == [1, 1, 0]  # MAV_RESULT_TEMPORARILY_REJECTED twice, then ACCEPTED
        assert time.monotonic() - t0 >= 0.2 + 0.4  # the backoff waited
        assert d.airborne
    finally:
        await d.close()
        await emu.stop()


class _PtyBridge(asyncio.DatagramProtocol):
    """A serial line: the driver opens the pty's slave as a UART; the master end is wired to
    the emulator's UDP ports, byte for byte (no framing: MAVLink parsers resynchronise)."""

    def __init__(self, instance):
        self.master, slave = os.openpty()
        self.device = os.ttyname(slave)
        self.slave = slave
        self.emulator = ("127.0.0.1", 14580 + instance)
        self.transport = None

    def connection_made(self, transport):
        self.transport = transport
        asyncio.get_running_loop().add_reader(self.master, self._from_driver)

    def _from_driver(self):
        self.transport.sendto(os.read(self.master, 4096), self.emulator)

    def datagram_received(self, data, addr):
        os.write(self.master, data)

    def close(self):
        asyncio.get_running_loop().remove_reader(self.master)
        self.transport.close()
        os.close(self.master)
        os.close(self.slave)


async def test_the_driver_flies_over_a_serial_line():
    i = random.randint(160, 199)
    emu = await Px4Emulator(i, speedup=5).start()
    bridge = _PtyBridge(i)
    await asyncio.get_running_loop().create_datagram_endpoint(lambda: bridge, local_addr=("127.0.0.1", 14540 + i))
    d = MavlinkDriver(f"serial:{bridge.device}:921600", (0.0, 0.0, 0.0), hover_m=1.5)
    try:
        await d.connect()
        assert d.autopilot == "px4" and d.where.startswith("serial /dev/")
        await d.arm_takeoff()
        await d.go_to((2.0, 3.0, 2.5), tolerance_m=0.3)
        assert abs(emu.pos[0] - 3.0) < 0.35 and abs(emu.pos[1] - 2.0) < 0.35  # north = y, east = x
        await d.land()
    finally:
        await d.close()
        bridge.close()
        await emu.stop()


def test_a_bad_link_string_is_a_clear_error():
    from agents.drivers.mavlink import parse_link
    from swarm.errors import InputError

    assert parse_link("udp:0.0.0.0:14540") == ("udp", "0.0.0.0", 14540)
    assert parse_link("serial:/dev/ttyAMA0") == ("serial", "/dev/ttyAMA0", 921600)
    for bad in ("tcp:1.2.3.4:5", "udp:14540", "serial:", "serial:/dev/x:fast", "udp:h:70000"):
        with pytest.raises(InputError, match="expected udp:HOST:PORT"):
            parse_link(bad)


async def test_a_missing_serial_device_is_a_clear_error():
    d = MavlinkDriver("serial:/dev/does-not-exist:57600", (0.0, 0.0, 0.0))
    with pytest.raises(MavlinkError, match="cannot open serial /dev/does-not-exist at 57600 baud"):
        await d.connect()
    await d.close()
