"""The PX4 emulator on real UDP MAVLink (loopback), driven by a pymavlink client."""

import asyncio
import contextlib
import os
import random
import subprocess
import sys

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from sim.autopilot import Px4Emulator  # noqa: E402
from swarm.autopilot_modes import MAIN_AUTO, MAIN_OFFBOARD, SUB_LOITER  # noqa: E402
from tests.mavlink_peer import Client, wait_for  # noqa: E402

# autopilot instances 160-199 (MAVLink UDP 14700-14779): one worker runs the tests in this block
# of instances, one at a time (tests/conftest.py); they wait for autopilot timers and rates
pytestmark = [pytest.mark.xdist_group("mavlink-160-199"), pytest.mark.wall_clock(nice=5)]


class Gcs(Client):
    """A minimal companion: binds 14540+i as PX4's peer does; its commands and setpoints go
    to instance i's system."""

    def __init__(self, instance):
        super().__init__(("127.0.0.1", 14580 + instance))
        self.sysid = 1 + instance

    @property
    def heartbeats(self):
        return self.got["HEARTBEAT"]

    @property
    def positions(self):
        return self.got["LOCAL_POSITION_NED"]

    async def command(self, cmd, *params):
        return await super().command(self.sysid, cmd, *params)

    def setpoint(self, x, y, z):
        super().setpoint(self.sysid, x, y, z)


INSTANCE = random.randint(160, 199)


@contextlib.asynccontextmanager
async def connected(**emulator_args):
    """An emulator (instance INSTANCE, auto-disarm after 1.5 s) and a Gcs that has heard it."""
    emu = await Px4Emulator(INSTANCE, auto_disarm_s=1.5, **emulator_args).start()
    loop = asyncio.get_running_loop()
    _, gcs = await loop.create_datagram_endpoint(lambda: Gcs(INSTANCE), local_addr=("127.0.0.1", 14540 + INSTANCE))
    for _ in range(100):
        if gcs.heartbeats:
            break
        await asyncio.sleep(0.05)
    try:
        yield emu, gcs
    finally:
        gcs.transport.close()
        await emu.stop()


@pytest.fixture
async def pair():
    async with connected() as (emu, gcs):
        yield emu, gcs


async def test_boots_in_hold_as_px4(pair):
    emu, gcs = pair
    hb = gcs.heartbeats[-1]
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4 and hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert gcs.mode() == (MAIN_AUTO, SUB_LOITER) and not gcs.armed()
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


async def test_offboard_needs_a_setpoint_stream_first(pair):
    emu, gcs = pair
    r = await gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, MAIN_OFFBOARD)
    assert r == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    for _ in range(10):  # 0.5 s at 20 Hz
        gcs.setpoint(0, 0, -3)
        await asyncio.sleep(0.05)
    assert await gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, MAIN_OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
    assert await wait_for(lambda: gcs.mode() == (MAIN_OFFBOARD, 0), 3)


async def test_auto_disarm_without_take_off(pair):
    emu, gcs = pair
    assert await gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert await wait_for(gcs.armed, 3)
    assert await wait_for(lambda: not gcs.armed(), 5)  # auto_disarm_s = 1.5 here (PX4: 10 s)


async def test_offboard_flight_then_failsafe_to_hold_when_the_stream_stops(pair):
    emu, gcs = pair
    assert await gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    streaming = True

    async def stream():
        while streaming:
            gcs.setpoint(2.0, 1.0, -3.0)
            await asyncio.sleep(0.05)

    task = asyncio.create_task(stream())
    await asyncio.sleep(0.3)
    assert await gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, MAIN_OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
    assert await wait_for(lambda: gcs.positions and abs(gcs.positions[-1].z + 3.0) < 0.2
                          and abs(gcs.positions[-1].x - 2.0) < 0.2, 10)
    streaming = False
    await task
    assert await wait_for(lambda: gcs.mode() == (MAIN_AUTO, SUB_LOITER), 4)
    assert gcs.armed()  # holds in the air
    assert await gcs.command(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
    assert await wait_for(lambda: not gcs.armed() and gcs.positions[-1].z > -0.1, 15)


class Stream:
    """The companion's offboard setpoint stream at 20 Hz, to ``target`` (NED, m)."""

    def __init__(self, gcs, target):
        self.gcs, self.target = gcs, list(target)
        self.task = asyncio.create_task(self._run())

    async def _run(self):
        while True:
            self.gcs.setpoint(*self.target)
            await asyncio.sleep(0.05)

    async def close(self):
        self.task.cancel()
        await asyncio.gather(self.task, return_exceptions=True)


def near(gcs, ned, tol_m=0.2):
    p = gcs.positions[-1]
    return abs(p.x - ned[0]) < tol_m and abs(p.y - ned[1]) < tol_m and abs(p.z - ned[2]) < tol_m


async def offboard_to(gcs, stream, ned):
    """Arm, switch to OFFBOARD and fly to ``ned``."""
    stream.target = list(ned)
    assert await gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert await wait_for(gcs.armed, 3)
    assert await gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, MAIN_OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
    assert await wait_for(lambda: near(gcs, ned), 10), (gcs.positions[-1], ned)


@pytest.mark.parametrize("ending", ["land", "rtl", "disarm on the ground", "auto-disarm"])
async def test_after_a_landing_or_disarm_the_vehicle_arms_and_flies_a_second_sortie(ending):
    async with connected(speedup=4) as (emu, gcs):
        stream = Stream(gcs, (0.0, 0.0, -3.0))
        try:
            await asyncio.sleep(0.3)
            if ending == "auto-disarm":  # armed, never took off: PX4 disarms on its own
                assert await gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
                assert await wait_for(gcs.armed, 3)
            else:
                await offboard_to(gcs, stream, (1.0, 2.0, -3.0))
            if ending == "land":
                assert await gcs.command(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
            elif ending == "rtl":
                assert await gcs.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == mavlink.MAV_RESULT_ACCEPTED
            elif ending == "disarm on the ground":  # down by setpoint, still armed in OFFBOARD
                stream.target = [1.0, 2.0, 0.0]
                assert await wait_for(lambda: near(gcs, stream.target, 0.05), 10)
                assert await gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_ACCEPTED
            assert await wait_for(lambda: not gcs.armed() and gcs.positions[-1].z > -0.1, 15)
            landed_at = gcs.positions[-1]
            # the second sortie: the same commands, flown as the first was
            await offboard_to(gcs, stream, (landed_at.x - 1.0, landed_at.y + 1.0, -2.0))
            assert await gcs.command(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
            assert await wait_for(lambda: not gcs.armed() and gcs.positions[-1].z > -0.1, 15)
            assert emu.background.crashed is None
        finally:
            await stream.close()


def test_a_crashed_emulator_logs_its_traceback_and_swarm_autopilot_exits_non_zero():
    r = subprocess.run([sys.executable, "-m", "swarm.cli", "autopilot", "--instance", str(INSTANCE),
                        "--speedup", "4", "--fail-after-s", "2"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    assert "Traceback (most recent call last)" in r.stderr and "in _physics" in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith(f"swarm: error: PX4 emulator {INSTANCE} physics crashed")
