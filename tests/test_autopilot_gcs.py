"""The PX4 emulator as a ground station and a companion see it, on real UDP MAVLink
(loopback), with pymavlink clients: parameters, honest answers, the second link."""

import asyncio
import contextlib
import math
import os
import random
import struct
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from sim.autopilot import HOME_ALT_M, Px4Emulator  # noqa: E402
from swarm.autopilot_modes import MAIN_AUTO, MAIN_OFFBOARD, SUB_LAND, SUB_LOITER  # noqa: E402
from sim.px4_params import PARAMS  # noqa: E402
from tests.mavlink_peer import Client, wait_for  # noqa: E402

# autopilot instances 80-119 (MAVLink UDP 14620-14699): one worker runs the tests in this block
# of instances, one at a time (tests/conftest.py); they wait for autopilot timers and rates
pytestmark = [pytest.mark.xdist_group("mavlink-80-119"), pytest.mark.wall_clock(nice=5)]

M = mavlink
NAN = float("nan")


def bytewise(value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", value))[0]


@contextlib.asynccontextmanager
async def vehicle(with_gcs=False, **args):
    """An emulator, a companion bound on 14540+i (as PX4's partner) and, if asked, a ground
    station bound on the emulator's ground-station port. Yields (emulator, companion, gcs)."""
    i = random.randint(81, 99)
    gcs_port = 24000 + i + 100 * random.randint(0, 9)
    emu = await Px4Emulator(i, gcs_port=gcs_port, **args).start()
    loop = asyncio.get_running_loop()
    _, companion = await loop.create_datagram_endpoint(lambda: Client(("127.0.0.1", 14580 + i), 245, 191),
                                                       local_addr=("127.0.0.1", 14540 + i))
    gcs = None
    if with_gcs:
        _, gcs = await loop.create_datagram_endpoint(lambda: Client(("127.0.0.1", 18570 + i)),
                                                     local_addr=("127.0.0.1", gcs_port))
    try:
        assert await companion.next("HEARTBEAT", since=0) is not None
        yield emu, companion, gcs
        assert emu.background.crashed is None
    finally:
        companion.transport.close()
        if gcs is not None:
            gcs.transport.close()
        await emu.stop()


async def load_params(client, sysid, timeout_s=3.0):
    n = len(client.got["PARAM_VALUE"])
    client.mav.send(client.mav.param_request_list_encode(sysid, 1))
    await asyncio.sleep(0.2)
    await wait_for(lambda: len(client.got["PARAM_VALUE"]) > n and
                   len(client.got["PARAM_VALUE"]) - n > client.got["PARAM_VALUE"][-1].param_count, timeout_s)
    return client.got["PARAM_VALUE"][n:]


async def set_param(client, sysid, name, value, kind):
    wire = struct.unpack("<f", struct.pack("<i", value))[0] if kind == M.MAV_PARAM_TYPE_INT32 else value
    client.mav.send(client.mav.param_set_encode(sysid, 1, name.encode(), wire, kind))
    return await client.next("PARAM_VALUE", lambda p: p.param_id == name, 2.0)


# -- parameters --------------------------------------------------------------------------
async def test_the_parameter_list_comes_with_px4_names_types_and_int32_values_bytewise():
    async with vehicle() as (emu, companion, _):
        values = await load_params(companion, emu.sysid)
        assert values[0].param_id == "_HASH_CHECK" and values[0].param_index in (-1, 65535)
        listed = {p.param_id: p for p in values[1:]}
        assert len(listed) == values[1].param_count == len(PARAMS)
        assert sorted(p.param_index for p in listed.values()) == list(range(len(PARAMS)))
        assert listed["MAV_SYS_ID"].param_type == M.MAV_PARAM_TYPE_INT32
        assert bytewise(listed["MAV_SYS_ID"].param_value) == emu.sysid  # bytes, not 1.0 + i as a float
        assert bytewise(listed["SYS_AUTOSTART"].param_value) == 10040  # PX4 SITL's SIH quadrotor
        assert bytewise(listed["GF_ACTION"].param_value) == 2 and bytewise(listed["NAV_DLL_ACT"].param_value) == 0
        assert listed["COM_OF_LOSS_T"].param_type == M.MAV_PARAM_TYPE_REAL32
        assert listed["COM_OF_LOSS_T"].param_value == 1.0
        assert listed["BAT_CRIT_THR"].param_value == pytest.approx(0.07)  # a fraction, as PX4's
        assert listed["MPC_XY_VEL_MAX"].param_value == 2.0  # the emulator's speed, as an airframe sets it


async def test_read_by_name_and_index_and_an_unknown_name_gets_param_error():
    async with vehicle() as (emu, companion, _):
        companion.mav.send(companion.mav.param_request_read_encode(emu.sysid, 1, b"MIS_TAKEOFF_ALT", -1))
        by_name = await companion.next("PARAM_VALUE", lambda p: p.param_id == "MIS_TAKEOFF_ALT")
        assert by_name is not None and by_name.param_value == 2.5
        companion.mav.send(companion.mav.param_request_read_encode(emu.sysid, 1, b"", by_name.param_index))
        by_index = await companion.next("PARAM_VALUE")
        assert by_index.param_id == "MIS_TAKEOFF_ALT"
        companion.mav.send(companion.mav.param_request_read_encode(emu.sysid, 1, b"NO_SUCH_PARAM", -1))
        err = await companion.next("PARAM_ERROR")
        assert err is not None and err.param_id == "NO_SUCH_PARAM" and err.error == M.MAV_PARAM_ERROR_DOES_NOT_EXIST


async def test_param_set_is_echoed_on_both_links_and_a_type_mismatch_changes_nothing():
    async with vehicle(with_gcs=True) as (emu, companion, gcs):
        echo = await set_param(companion, emu.sysid, "COM_OF_LOSS_T", 3.0, M.MAV_PARAM_TYPE_REAL32)
        assert echo is not None and echo.param_value == 3.0
        assert await gcs.next("PARAM_VALUE", lambda p: p.param_id == "COM_OF_LOSS_T", since=0) is not None
        echo = await set_param(gcs, emu.sysid, "COM_OBL_RC_ACT", 4, M.MAV_PARAM_TYPE_INT32)
        assert echo is not None and bytewise(echo.param_value) == 4
        assert await set_param(companion, emu.sysid, "COM_OBL_RC_ACT", 3.0, M.MAV_PARAM_TYPE_REAL32) is None
        assert emu.params["COM_OBL_RC_ACT"] == 4


async def test_set_parameters_change_how_the_vehicle_behaves():
    async with vehicle(speedup=4) as (emu, companion, _):
        sysid = emu.sysid
        for name, value in (("COM_OF_LOSS_T", 2.0), ("MPC_XY_VEL_MAX", 0.5), ("COM_OBL_RC_ACT", 4)):
            assert await set_param(companion, sysid, name, value,
                                   M.MAV_PARAM_TYPE_INT32 if name == "COM_OBL_RC_ACT" else M.MAV_PARAM_TYPE_REAL32)
        streaming = True

        async def stream():
            while streaming:
                companion.setpoint(sysid, 0.0, 0.0, -2.0)
                await asyncio.sleep(0.05)

        task = asyncio.create_task(stream())
        try:
            assert await companion.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
            await asyncio.sleep(0.2)
            assert await companion.command(sysid, M.MAV_CMD_DO_SET_MODE, 1, MAIN_OFFBOARD) == M.MAV_RESULT_ACCEPTED
            assert await wait_for(lambda: abs(companion.ned()[2] + 2.0) < 0.1, 10)
            # MPC_XY_VEL_MAX 0.5 m/s: 2 m north take 4 s of vehicle time, 1 s of wall time here
            started = time.monotonic()
            while streaming and time.monotonic() - started < 3:
                companion.setpoint(sysid, 2.0, 0.0, -2.0)
                await asyncio.sleep(0.05)
                speed = math.hypot(companion.got["LOCAL_POSITION_NED"][-1].vx, companion.got["LOCAL_POSITION_NED"][-1].vy)
                assert speed <= 0.5 * 1.05
                if companion.ned()[0] > 1.95:
                    break
            assert time.monotonic() - started > 0.9
        finally:
            streaming = False
            await task
        lost = time.monotonic()  # COM_OF_LOSS_T 2 s (wall time), then COM_OBL_RC_ACT 4: Land
        assert await wait_for(lambda: companion.mode() != (MAIN_OFFBOARD, 0), 5)
        assert time.monotonic() - lost > 1.8
        assert companion.mode() == (MAIN_AUTO, SUB_LAND)
        text = await companion.next("STATUSTEXT", lambda t: "offboard control lost" in t.text, since=0)
        assert text is not None and text.severity == M.MAV_SEVERITY_CRITICAL


async def test_com_disarm_prflt_and_mis_takeoff_alt_when_set():
    async with vehicle(speedup=4) as (emu, companion, _):
        sysid = emu.sysid
        assert await set_param(companion, sysid, "COM_DISARM_PRFLT", 0.5, M.MAV_PARAM_TYPE_REAL32)
        assert await companion.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        armed_at = time.monotonic()
        assert await wait_for(companion.armed, 3)
        assert await wait_for(lambda: not companion.armed(), 3)
        assert time.monotonic() - armed_at < 2.0  # PX4's default is 10 s
        assert await set_param(companion, sysid, "COM_DISARM_PRFLT", 10.0, M.MAV_PARAM_TYPE_REAL32)
        assert await set_param(companion, sysid, "MIS_TAKEOFF_ALT", 4.0, M.MAV_PARAM_TYPE_REAL32)
        assert await companion.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert await companion.command(sysid, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == M.MAV_RESULT_ACCEPTED
        assert await wait_for(lambda: companion.mode() == (MAIN_AUTO, SUB_LOITER) and companion.ned()[2] < -3.8, 10)
        assert abs(companion.ned()[2] + 4.0) < 0.15


# -- honest answers ------------------------------------------------------------------------
async def test_nav_takeoff_param7_is_amsl_with_mis_takeoff_alt_as_the_least():
    async with vehicle(speedup=4) as (emu, companion, _):
        sysid = emu.sysid
        assert await companion.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        result = await companion.command(sysid, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, HOME_ALT_M + 4.0)
        assert result == M.MAV_RESULT_ACCEPTED
        assert await wait_for(lambda: companion.mode() == (MAIN_AUTO, SUB_LOITER) and companion.ned()[2] < -3.8, 10)
        assert abs(companion.ned()[2] + 4.0) < 0.15
        assert await companion.command(sysid, M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
        assert await wait_for(lambda: not companion.armed(), 15)
        # 5 m AMSL is below the ground: PX4 takes off to MIS_TAKEOFF_ALT and says so
        assert await companion.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert await companion.command(sysid, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 5.0) == M.MAV_RESULT_ACCEPTED
        text = await companion.next("STATUSTEXT", lambda t: "minimum takeoff altitude" in t.text, since=0)
        assert text is not None and text.severity == M.MAV_SEVERITY_CRITICAL
        assert await wait_for(lambda: companion.mode() == (MAIN_AUTO, SUB_LOITER) and companion.ned()[2] < -2.3, 10)
        assert abs(companion.ned()[2] + 2.5) < 0.15


async def test_request_message_sends_it_or_denies_and_autopilot_version_has_px4_capabilities():
    async with vehicle() as (emu, companion, _):
        sysid = emu.sysid
        assert await companion.command(sysid, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) \
            == M.MAV_RESULT_ACCEPTED
        version = await companion.next("AUTOPILOT_VERSION", since=0)
        assert version is not None
        caps = version.capabilities
        assert caps & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE and caps & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert caps & M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT and caps & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        assert not caps & M.MAV_PROTOCOL_CAPABILITY_FTP  # it has none: no client should try it
        assert version.flight_sw_version >> 24 == 1
        n = len(companion.got["HOME_POSITION"])
        assert await companion.command(sysid, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) \
            == M.MAV_RESULT_ACCEPTED
        assert len(companion.got["HOME_POSITION"]) > n  # sent before the ACK, as PX4 does
        assert await companion.command(sysid, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_CAMERA_INFORMATION) \
            == M.MAV_RESULT_DENIED
        assert await companion.command(sysid, M.MAV_CMD_REQUEST_MESSAGE, NAN) == M.MAV_RESULT_DENIED


async def test_set_message_interval_changes_the_rate_on_that_link_only():
    async with vehicle(with_gcs=True) as (emu, companion, gcs):
        sysid = emu.sysid

        async def rate(client, kind, seconds=1.0):
            n = len(client.got[kind])
            await asyncio.sleep(seconds)
            return (len(client.got[kind]) - n) / seconds

        assert 12 <= await rate(gcs, "ATTITUDE") <= 17  # PX4's normal-mode 15 Hz
        assert 0.5 <= await rate(gcs, "GPS_RAW_INT", 2.0) <= 1.6
        assert await gcs.command(sysid, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 200_000) \
            == M.MAV_RESULT_ACCEPTED
        assert 4 <= await rate(gcs, "ATTITUDE") <= 6
        assert await rate(companion, "ATTITUDE") > 40  # the onboard link keeps its own rate
        assert await gcs.command(sysid, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1) \
            == M.MAV_RESULT_ACCEPTED
        assert await rate(gcs, "ATTITUDE", 1.0) == 0
        assert await gcs.command(sysid, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 0) \
            == M.MAV_RESULT_ACCEPTED
        assert await rate(gcs, "ATTITUDE") > 10  # back to the default
        assert await gcs.command(sysid, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_CAMERA_INFORMATION, 1e5) \
            == M.MAV_RESULT_FAILED
        assert await gcs.command(sysid, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, NAN) \
            == M.MAV_RESULT_DENIED


async def test_a_command_for_another_system_is_not_obeyed():
    async with vehicle() as (emu, companion, _):
        assert await companion.command(emu.sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_system=42) \
            == M.MAV_RESULT_FAILED
        await asyncio.sleep(1.2)
        assert not companion.armed() and not emu.armed


async def test_nan_and_out_of_range_integer_parameters_are_denied_and_the_emulator_lives_on():
    async with vehicle() as (emu, companion, _):
        sysid = emu.sysid
        assert await companion.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, NAN) == M.MAV_RESULT_DENIED
        assert await companion.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 7) == M.MAV_RESULT_DENIED
        assert await companion.command(sysid, M.MAV_CMD_DO_SET_MODE, NAN, MAIN_AUTO, SUB_LOITER) == M.MAV_RESULT_DENIED
        assert await companion.command(sysid, M.MAV_CMD_DO_SET_MODE, 1, 1e9, 0) == M.MAV_RESULT_DENIED
        assert await companion.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert await companion.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, NAN) == M.MAV_RESULT_ACCEPTED
        assert not emu.armed
        assert await companion.command_int(sysid, M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL, -1, NAN, 0, NAN,
                                           0, 0, 600.0) == M.MAV_RESULT_DENIED
        assert await companion.command_int(sysid, M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL, -1, 1, 0, NAN,
                                           0x7FF80000, 0x7FF80000, 600.0) == M.MAV_RESULT_DENIED
        assert emu.background.crashed is None


async def test_unknown_auto_sub_modes_mission_without_a_mission_and_stick_modes_are_rejected():
    async with vehicle() as (emu, companion, _):
        sysid = emu.sysid
        assert await companion.command(sysid, M.MAV_CMD_DO_SET_MODE, 1, MAIN_AUTO, 12) \
            == M.MAV_RESULT_TEMPORARILY_REJECTED
        assert await companion.next("STATUSTEXT", lambda t: t.text == "Unsupported auto mode", since=0)
        assert await companion.command(sysid, M.MAV_CMD_DO_SET_MODE, 1, MAIN_AUTO, 4) \
            == M.MAV_RESULT_TEMPORARILY_REJECTED  # Mission, and there is none
        assert await companion.command(sysid, M.MAV_CMD_DO_SET_MODE, 1, 3, 0) \
            == M.MAV_RESULT_TEMPORARILY_REJECTED  # Position: no sticks
        assert await companion.command(sysid, M.MAV_CMD_DO_SET_MODE, 1, MAIN_AUTO, SUB_LAND) == M.MAV_RESULT_ACCEPTED
        assert await wait_for(lambda: companion.mode() == (MAIN_AUTO, SUB_LAND), 3)


async def test_the_battery_failsafe_follows_com_low_bat_act_and_tells_each_level():
    async with vehicle(speedup=20, flight_time_s=30.0) as (emu, companion, _):
        sysid = emu.sysid
        assert await set_param(companion, sysid, "COM_LOW_BAT_ACT", 0, M.MAV_PARAM_TYPE_INT32)  # warnings only
        assert await companion.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert await companion.command(sysid, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == M.MAV_RESULT_ACCEPTED
        for word, severity in (("Low", M.MAV_SEVERITY_WARNING), ("Critical", M.MAV_SEVERITY_CRITICAL),
                               ("Emergency", M.MAV_SEVERITY_EMERGENCY)):
            text = await companion.next("STATUSTEXT", lambda t: t.text.startswith(f"{word} battery"), 5, since=0)
            assert text is not None and text.severity == severity
        assert companion.mode() == (MAIN_AUTO, SUB_LOITER) and companion.armed()  # told, not acted on
        assert await set_param(companion, sysid, "COM_LOW_BAT_ACT", 2, M.MAV_PARAM_TYPE_INT32)  # land
        assert await wait_for(lambda: companion.mode() == (MAIN_AUTO, SUB_LAND), 3)


async def test_set_mode_message_and_mission_start_without_a_mission():
    async with vehicle() as (emu, companion, _):
        sysid = emu.sysid
        companion.mav.send(companion.mav.set_mode_encode(sysid, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                         (MAIN_AUTO << 16) | (SUB_LAND << 24)))
        assert await wait_for(lambda: companion.mode() == (MAIN_AUTO, SUB_LAND), 3)
        assert await companion.command(sysid, M.MAV_CMD_MISSION_START) == M.MAV_RESULT_DENIED


async def test_command_int_repositions_and_takes_off_and_refuses_the_rest():
    async with vehicle(speedup=4) as (emu, companion, _):
        sysid = emu.sysid
        assert await companion.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert await companion.command_int(sysid, M.MAV_CMD_NAV_TAKEOFF, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                           0, 0, 0, NAN, 2147483647, 2147483647, 3.0) == M.MAV_RESULT_ACCEPTED
        assert await wait_for(lambda: companion.mode() == (MAIN_AUTO, SUB_LOITER) and companion.ned()[2] < -2.8, 10)
        lat, lon = emu.geodetic(4.0, -3.0)  # a ground station's "go to" 4 m north, 3 m west, 5 m up
        assert await companion.command_int(sysid, M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL, -1, 1, 0, NAN,
                                           int(lat * 1e7), int(lon * 1e7), HOME_ALT_M + 5.0) == M.MAV_RESULT_ACCEPTED
        assert await wait_for(lambda: math.dist(companion.ned(), (4.0, -3.0, -5.0)) < 0.2, 15)
        assert companion.mode() == (MAIN_AUTO, SUB_LOITER)
        assert await companion.command_int(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0) \
            == M.MAV_RESULT_UNSUPPORTED


async def test_mission_protocol_without_a_mission_and_an_upload_refused():
    async with vehicle() as (emu, companion, _):
        sysid = emu.sysid
        companion.mav.send(companion.mav.mission_request_list_encode(sysid, 1, M.MAV_MISSION_TYPE_MISSION))
        count = await companion.next("MISSION_COUNT")
        assert count is not None and count.count == 0 and count.target_system == 245
        companion.mav.send(companion.mav.mission_clear_all_encode(sysid, 1, M.MAV_MISSION_TYPE_MISSION))
        ack = await companion.next("MISSION_ACK")
        assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
        companion.mav.send(companion.mav.mission_count_encode(sysid, 1, 3, M.MAV_MISSION_TYPE_MISSION))
        ack = await companion.next("MISSION_ACK")
        assert ack is not None and ack.type == M.MAV_MISSION_DENIED
        assert not companion.got["MISSION_REQUEST_INT"]  # no item asked for


async def test_ftp_is_refused_at_once_timesync_and_ping_are_answered():
    async with vehicle() as (emu, companion, _):
        sysid = emu.sysid
        open_ro = struct.pack("<HBBBBBBI", 7, 0, 4, 16, 0, 0, 0, 0) + b"@PARAM/param.pck"  # OpenFileRO, seq 7
        companion.mav.send(companion.mav.file_transfer_protocol_encode(0, sysid, 1, list(open_ro.ljust(251, b"\0"))))
        reply = await companion.next("FILE_TRANSFER_PROTOCOL", timeout_s=1.0)
        assert reply is not None
        seq, _, opcode, size, req_opcode = struct.unpack_from("<HBBBB", bytes(reply.payload))
        assert (seq, opcode, size, req_opcode) == (8, 129, 1, 4) and reply.payload[12] == 7  # NAK UnknownCommand
        companion.mav.send(companion.mav.timesync_encode(0, 123456789))
        sync = await companion.next("TIMESYNC", lambda t: t.ts1 == 123456789, timeout_s=1.0)
        assert sync is not None and sync.tc1 > 0
        companion.mav.send(companion.mav.ping_encode(42_000, 9, 0, 0))
        pong = await companion.next("PING", timeout_s=1.0)
        assert pong is not None and (pong.time_usec, pong.seq, pong.target_system) == (42_000, 9, 245)


# -- links and telemetry -------------------------------------------------------------------
async def test_the_ground_station_link_shows_a_flight_the_companion_flies():
    async with vehicle(with_gcs=True, speedup=4) as (emu, companion, gcs):
        sysid = emu.sysid
        assert await gcs.next("HEARTBEAT", since=0) is not None
        hb = gcs.got["HEARTBEAT"][-1]
        assert hb.autopilot == M.MAV_AUTOPILOT_PX4 and hb.get_srcSystem() == sysid
        gps = await gcs.next("GPS_RAW_INT", since=0)
        assert gps.fix_type == M.GPS_FIX_TYPE_3D_FIX and gps.satellites_visible >= 6
        assert await companion.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert await companion.command(sysid, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == M.MAV_RESULT_ACCEPTED
        texts = [await gcs.next("STATUSTEXT", lambda t, s=s: t.text == s, since=0)
                 for s in ("Armed by external command", "Takeoff detected")]
        assert all(texts)
        hud = await gcs.next("VFR_HUD", lambda h: h.alt > HOME_ALT_M + 2.0)
        assert hud is not None and hud.throttle > 0
        assert await gcs.next("ATTITUDE") is not None
        assert await gcs.command(sysid, M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED  # the crew lands it
        assert await wait_for(lambda: not companion.armed(), 15)
        assert await gcs.next("STATUSTEXT", lambda t: t.text == "Disarmed by landing", since=0)


async def test_the_offboard_link_adopts_its_first_partner():
    i = random.randint(81, 99)
    emu = await Px4Emulator(i, gcs_port=None).start()
    loop = asyncio.get_running_loop()
    # a companion that did not bind 14540+i: PX4 answers it where it wrote from
    _, first = await loop.create_datagram_endpoint(lambda: Client(("127.0.0.1", 14580 + i), 245, 191),
                                                   local_addr=("127.0.0.1", 0))
    _, second = await loop.create_datagram_endpoint(lambda: Client(("127.0.0.1", 14580 + i), 246, 191),
                                                    local_addr=("127.0.0.1", 0))
    try:
        first.mav.send(first.mav.heartbeat_encode(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        assert await first.next("HEARTBEAT", since=0, timeout_s=3.0) is not None
        second.mav.send(second.mav.heartbeat_encode(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        assert await first.next("HEARTBEAT", timeout_s=2.0) is not None  # still the partner
        assert not second.got["HEARTBEAT"]
    finally:
        first.transport.close()
        second.transport.close()
        await emu.stop()
