"""Background tasks: a crash is logged with its traceback and ends the owner's wait."""

import asyncio
import logging

import pytest

from swarm.background import Background, TaskCrashed
from tests.conftest import StubInstrument


async def _crash_after(s):
    await asyncio.sleep(s)
    raise ZeroDivisionError("a bug in a loop")


async def test_a_crashing_task_is_logged_with_its_traceback_and_ends_the_wait(caplog):
    bg = Background(logging.getLogger("test.background"))
    stop = asyncio.Event()
    bg.start(asyncio.sleep(60), "idle loop")
    bg.start(_crash_after(0.05), "buggy loop")
    with caplog.at_level(logging.ERROR, "test.background"):
        with pytest.raises(TaskCrashed, match="buggy loop crashed: ZeroDivisionError") as info:
            await asyncio.wait_for(bg.until(stop), 5)
    assert isinstance(info.value.__cause__, ZeroDivisionError)
    [record] = caplog.records
    assert record.exc_info[0] is ZeroDivisionError  # the traceback goes to the log
    with pytest.raises(TaskCrashed):  # a later wait fails at once
        await asyncio.wait_for(bg.until(stop), 1)
    await bg.cancel()


async def test_a_set_event_or_a_finished_task_ends_the_wait_and_cancelled_tasks_are_no_crash(caplog):
    bg = Background(logging.getLogger("test.background"))
    stop = asyncio.Event()
    loop_task = bg.start(asyncio.sleep(60), "idle loop")
    asyncio.get_running_loop().call_later(0.05, stop.set)
    await asyncio.wait_for(bg.until(stop), 5)
    job = bg.start(asyncio.sleep(0.05), "short job")
    await asyncio.wait_for(bg.until(asyncio.Event(), job), 5)
    await bg.cancel()
    assert loop_task.cancelled() and bg.crashed is None and not caplog.records


class _FaultyInstrument(StubInstrument):
    """A TDLAS whose read fails (a driver error on the serial line, say), otherwise healthy."""

    name = "faulty"

    def read(self, ugv_id, uav_id, ugv_m, uav_m, time_s, wall_window=None):
        raise OSError("TDLAS not responding")

    read_window = read


async def test_an_agent_whose_job_crashes_goes_down_with_the_traceback_in_its_log(tmp_path):
    import time

    from agents.base import MissionClock
    from agents.sensor import SensorAgent
    from swarm import protocol
    from swarm.bus import Bus, open_session, zenoh_config

    session = open_session(zenoh_config("peer"))
    bus = Bus(session, asyncio.get_running_loop())
    keys = protocol.Keys("faulty_sensor")
    agent = SensorAgent("tdlas_ugv0", "ugv0", bus, keys, _FaultyInstrument(), 0.0, MissionClock(), tmp_path)
    run = asyncio.create_task(agent.run(asyncio.Event()))
    try:
        await asyncio.sleep(0.5)  # subscribed and alive
        put = lambda key, msg: bus.put(key, protocol.encode(msg))  # noqa: E731
        put(keys.control(), protocol.Control("start", time.time(), 10.0, 0.0))
        put(keys.task("ugv0"), protocol.Task(1, 0, "ugv0", "uav0", (2.5, 2.5, 0.5), (2.5, 8.5, 5.5), "p", 0.0))
        await asyncio.sleep(0.2)
        for kind, vid, pos in (("ugv", "ugv0", (2.5, 2.5, 0.5)), ("uav", "uav0", (2.5, 8.5, 5.5))):
            put(keys.status(kind, vid), protocol.Status(vid, 1, "arrived", pos, 1.0, "", 0.0))
        with pytest.raises(TaskCrashed, match="reading of task 1 crashed: OSError: TDLAS not responding"):
            await asyncio.wait_for(run, 10)
    finally:
        run.cancel()
        bus.close()
        session.close()
    log = (tmp_path / "tdlas_ugv0.log").read_text()
    assert "Traceback (most recent call last)" in log and "TDLAS not responding" in log
