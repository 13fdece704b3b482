"""Conformance: MAVSDK (an independent MAVLink client) flies the PX4 emulator as it flies PX4."""

import asyncio
import random

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from sim.autopilot import Px4Emulator

# MAVLink UDP ports 14540+i / 14580+i: one worker runs every such test, one at a time; they
# wait for autopilot timers and rates on the wall clock
pytestmark = [pytest.mark.xdist_group("mavlink"), pytest.mark.wall_clock]

# MAVSDK's FlightMode enum values
HOLD, LAND, OFFBOARD = 3, 6, 7


async def test_mavsdk_connects_arms_flies_offboard_and_lands():
    instance = random.randint(100, 200)
    emu = await Px4Emulator(instance).start()
    try:
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpin://0.0.0.0:{14540 + instance}")
            system = await sdk.first_autopilot(timeout_s=10.0)
            assert system is not None
            tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
            for _ in range(50):  # health arrives with the first SYS_STATUS / HOME_POSITION
                health = await tel.health()
                if health.is_armable and health.is_home_position_ok:
                    break
                await asyncio.sleep(0.1)
            assert health.is_armable and health.is_local_position_ok and health.is_global_position_ok
            assert await tel.flight_mode() == HOLD
            await act.arm()
            for _ in range(30):  # armed state comes with the next 1 Hz HEARTBEAT
                if await tel.armed():
                    break
                await asyncio.sleep(0.1)
            assert await tel.armed()
            await off.set_position_ned(PositionNedYaw(1.0, 2.0, -3.0, 0.0))
            await off.start()
            for _ in range(100):
                pv = (await tel.position_velocity_ned()).position
                if abs(pv.down_m + 3.0) < 0.1 and abs(pv.east_m - 2.0) < 0.1:
                    break
                await asyncio.sleep(0.1)
            assert abs(pv.north_m - 1.0) < 0.1 and abs(pv.east_m - 2.0) < 0.1 and abs(pv.down_m + 3.0) < 0.1
            for _ in range(30):
                if await tel.flight_mode() == OFFBOARD:
                    break
                await asyncio.sleep(0.1)
            assert await tel.flight_mode() == OFFBOARD
            pos = await tel.position()
            assert abs(pos.relative_altitude_m - 3.0) < 0.2 and 48.0 < pos.latitude_deg < 48.2
            await act.land()
            for _ in range(150):
                if not await tel.armed():
                    break
                await asyncio.sleep(0.1)
            assert not await tel.armed()
            assert await tel.flight_mode() == LAND
    finally:
        await emu.stop()
