"""Background tasks: a crash is logged with its traceback and ends the owner's wait."""

import asyncio
import logging

import pytest

from swarm.background import Background, TaskCrashed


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
