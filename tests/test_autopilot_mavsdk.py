"""Conformance: MAVSDK (an independent MAVLink client) flies the PX4 emulator as it flies PX4."""

import asyncio
import contextlib
import random

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.plugins.param import ParamError
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from sim.autopilot import Px4Emulator

# autopilot instances 80-119 (MAVLink UDP 14620-14699): one worker runs the tests in this block
# of instances, one at a time (tests/conftest.py); they wait for autopilot timers and rates
pytestmark = [pytest.mark.xdist_group("mavlink-80-119"), pytest.mark.wall_clock(nice=5)]

# MAVSDK's FlightMode enum values
HOLD, LAND, OFFBOARD = 3, 6, 7


@contextlib.asynccontextmanager
async def mavsdk_system(**emulator_args):
    """An emulator on a random instance of this block and MAVSDK's system for it, connected
    as a companion computer; yields (emulator, system)."""
    instance = random.randint(100, 119)
    emu = await Px4Emulator(instance, **emulator_args).start()
    try:
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpin://0.0.0.0:{14540 + instance}")
            system = await sdk.first_autopilot(timeout_s=10.0)
            assert system is not None
            yield emu, system
        assert emu.background.crashed is None
    finally:
        await emu.stop()


async def _until(probe, ok, tries=150, period_s=0.1):
    """Poll ``await probe()`` until ``ok(value)``; returns the last value."""
    for _ in range(tries):
        value = await probe()
        if ok(value):
            break
        await asyncio.sleep(period_s)
    return value


async def test_mavsdk_connects_arms_flies_offboard_and_lands():
    async with mavsdk_system() as (emu, system):
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        # health arrives with the first SYS_STATUS / HOME_POSITION
        health = await _until(tel.health, lambda h: h.is_armable and h.is_home_position_ok, tries=50)
        assert health.is_armable and health.is_local_position_ok and health.is_global_position_ok
        assert await tel.flight_mode() == HOLD
        await act.arm()
        assert await _until(tel.armed, bool, tries=30)  # armed state comes with the next 1 Hz HEARTBEAT
        await off.set_position_ned(PositionNedYaw(1.0, 2.0, -3.0, 0.0))
        await off.start()
        pv = (await _until(tel.position_velocity_ned, lambda v: abs(v.position.down_m + 3.0) < 0.1
                           and abs(v.position.east_m - 2.0) < 0.1, tries=100)).position
        assert abs(pv.north_m - 1.0) < 0.1 and abs(pv.east_m - 2.0) < 0.1 and abs(pv.down_m + 3.0) < 0.1
        assert await _until(tel.flight_mode, lambda m: m == OFFBOARD, tries=30) == OFFBOARD
        pos = await tel.position()
        assert abs(pos.relative_altitude_m - 3.0) < 0.2 and 48.0 < pos.latitude_deg < 48.2
        await act.land()
        assert not await _until(tel.armed, lambda a: not a, tries=150)
        assert await tel.flight_mode() == LAND


async def test_mavsdk_flies_two_sorties_in_a_row_with_a_disarm_on_the_pad_between():
    async with mavsdk_system(speedup=4) as (emu, system):
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        health = await _until(tel.health, lambda h: h.is_armable and h.is_home_position_ok)
        assert health.is_armable
        for sortie, (north, east) in enumerate(((1.0, 2.0), (-2.0, 1.0))):
            await act.arm()
            assert await _until(tel.armed, bool)
            await act.takeoff()  # AUTO.TAKEOFF to 2.5 m, then Hold
            pos = await _until(tel.position, lambda p: abs(p.relative_altitude_m - 2.5) < 0.15)
            assert abs(pos.relative_altitude_m - 2.5) < 0.15, sortie
            assert await _until(tel.flight_mode, lambda m: m == HOLD) == HOLD
            await off.set_position_ned(PositionNedYaw(north, east, -3.0, 0.0))
            await off.start()
            pv = await _until(tel.position_velocity_ned, lambda v: abs(v.position.north_m - north) < 0.1
                              and abs(v.position.east_m - east) < 0.1 and abs(v.position.down_m + 3.0) < 0.1)
            assert abs(pv.position.north_m - north) < 0.1 and abs(pv.position.east_m - east) < 0.1, sortie
            await act.land()
            assert not await _until(tel.armed, lambda a: not a)
            assert await tel.flight_mode() == LAND
            if sortie == 0:  # armed on the pad and disarmed again before the next sortie
                await act.arm()
                assert await _until(tel.armed, bool)
                await act.disarm()
                assert not await _until(tel.armed, lambda a: not a)


async def test_mavsdk_gets_and_sets_parameters_and_a_set_take_off_altitude_is_flown():
    async with mavsdk_system(speedup=4, gcs_port=None) as (emu, system):
        tel, act, param = TelemetryAsync(system), ActionAsync(system), ParamAsync(system)
        assert await param.get_param_int("MAV_SYS_ID") == 1 + emu.instance  # int32, bytewise
        assert await param.get_param_float("MIS_TAKEOFF_ALT") == 2.5
        everything = await param.get_all_params()
        assert len(everything.int_params) + len(everything.float_params) == len(emu.params)
        await param.set_param_float("MIS_TAKEOFF_ALT", 4.0)
        await param.set_param_int("COM_OBL_RC_ACT", 4)
        assert emu.params["MIS_TAKEOFF_ALT"] == 4.0 and emu.params["COM_OBL_RC_ACT"] == 4
        assert await param.get_param_float("MIS_TAKEOFF_ALT") == 4.0
        try:
            await param.get_param_float("NO_SUCH_PARAM")
            raise AssertionError("an unknown parameter was read")
        except ParamError:
            pass
        health = await _until(tel.health, lambda h: h.is_armable and h.is_home_position_ok)
        assert health.is_armable
        await act.arm()
        assert await _until(tel.armed, bool)
        await act.takeoff()  # to MIS_TAKEOFF_ALT, as just set
        pos = await _until(tel.position, lambda p: abs(p.relative_altitude_m - 4.0) < 0.15)
        assert abs(pos.relative_altitude_m - 4.0) < 0.15
        await act.land()
        assert not await _until(tel.armed, lambda a: not a)
