"""Background asyncio tasks that cannot die unnoticed.

An agent, a driver or the autopilot emulator runs loops that nobody awaits until
shutdown (a setpoint stream, a physics tick, a message pump). A plain
``asyncio.create_task`` that raises keeps its exception to itself until then, or for
ever: the owner carries on half-dead. :class:`Background` logs such a crash at once with
its traceback and makes the owner's :meth:`~Background.until` raise it, so that the
owner, and the process running it, go down with a non-zero exit.
"""

from __future__ import annotations

import asyncio
import logging


class TaskCrashed(RuntimeError):
    """A background task ended with an exception (its ``__cause__``)."""


class Background:
    """The background tasks of one owner.

    Parameters
    ----------
    log : logging.Logger
        Where a crash is logged, with its traceback.
    """

    def __init__(self, log: logging.Logger):
        self.log = log
        self.crashed: TaskCrashed | None = None
        """The first crash, or None."""
        self._tasks: set[asyncio.Task] = set()
        self._crash = asyncio.Event()

    def start(self, coro, name: str) -> asyncio.Task:
        """Run ``coro`` as a task named ``name``, watched for a crash."""
        task = asyncio.create_task(coro, name=name)
        self._tasks.add(task)
        task.add_done_callback(self._ended)
        return task

    def _ended(self, task: asyncio.Task) -> None:
        self._tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            self.fail(task.get_name(), task.exception())

    def fail(self, where: str, exc: BaseException) -> None:
        """Report a crash outside a task (a protocol callback): as if a task had raised."""
        self.log.error("%s crashed: %s: %s", where, type(exc).__name__, exc, exc_info=exc)
        if self.crashed is None:
            self.crashed = TaskCrashed(f"{where} crashed: {type(exc).__name__}: {exc}")
            self.crashed.__cause__ = exc
        self._crash.set()

    async def until(self, *events: asyncio.Event | asyncio.Future) -> None:
        """Until one of ``events`` is set (an Event) or done (a Future or task).

        Raises
        ------
        TaskCrashed
            As soon as a task of this owner crashes (also if one already has). Without
            ``events``, waits for that alone.
        """
        waiters = [asyncio.ensure_future(e.wait()) for e in events if isinstance(e, asyncio.Event)]
        crash = asyncio.ensure_future(self._crash.wait())
        others = [e for e in events if not isinstance(e, asyncio.Event)]
        try:
            await asyncio.wait([crash, *waiters, *others], return_when=asyncio.FIRST_COMPLETED)
        finally:
            for w in (crash, *waiters):
                w.cancel()
        if self.crashed is not None:
            raise self.crashed

    async def cancel(self) -> None:
        """Cancel every task still running and wait until they have ended."""
        tasks = list(self._tasks)
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)


async def stop_and_close(task: asyncio.Task | None, closers: list) -> None:
    """Cancel ``task`` (if any) and wait for it, then call and forget every closer: how a
    link that reads in a task and owns file descriptors or transports ends."""
    if task is not None:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
    for close in closers:
        close()
    closers.clear()
