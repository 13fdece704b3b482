"""The mission core: one brain for the fast simulator and the distributed runtime.

It consumes events (a beam was measured between these actual poses, a task failed, a swap
is done, a vehicle was lost or is back) and emits dispatches: "vehicle V, carry out your
part of task T now". It knows nothing of transport or of the true plume, and of time only
the mission clock that events carry. Its modules, each deciding one thing:

========================  ===============================================================
``events``                what goes in and out: tasks, dispatches, readings, records
``core``                  :class:`Mission`: events in, dispatches out; when to plan; the
                          shared reconstruction
``allocation``            which rover and drone measure a beam: ``pairs``, ``sections``,
                          ``free``, one class each, chosen once from ``swarm.mode``
``battery``               what a task costs a drone's battery, and when it swaps
``takeover``              when an idle drone takes a task off a busy one (free swarm)
``fleet``                 the books: queues, estimates, pending tasks, claimed points
========================  ===============================================================

Build one with :func:`swarm.build.make_mission` (from a ``Setup``).
"""

from swarm.mission.battery import BatteryBudget
from swarm.mission.core import MAX_CONSECUTIVE_FAILURES, Mission
from swarm.mission.events import BeamTask, Dispatch, Reading, Recorded, SwapTask

__all__ = ["BatteryBudget", "BeamTask", "Dispatch", "MAX_CONSECUTIVE_FAILURES", "Mission", "Reading",
           "Recorded", "SwapTask"]
