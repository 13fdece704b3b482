"""The MAVLink driver against the PX4 emulator, over real UDP on loopback."""

import asyncio
import random
import time

import pytest

from agents.drivers.mavlink import MavlinkDriver, MavlinkError
from sim.autopilot import MAIN_AUTO, SUB_LAND, Px4Emulator, px4_mode_of


async def test_drone_connects_takes_off_goes_to_enu_goals_and_lands():
    i = random.randint(201, 220)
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


async def test_setpoint_stream_keeps_10_hz_while_the_loop_is_busy():
    i = random.randint(221, 240)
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
    i = random.randint(241, 254)
    d = MavlinkDriver(14540 + i, (0.0, 0.0, 0.0), timeout_s=1.0)
    try:
        with pytest.raises(MavlinkError, match="no autopilot HEARTBEAT"):
            await d.connect()
    finally:
        await d.close()
