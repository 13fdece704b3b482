"""What goes into the mission core and what comes out of it.

In: a :class:`Reading` (a beam measured between the vehicles' actual poses), a failed task,
a finished battery swap, a vehicle lost or back. Out: :class:`Dispatch` es, each telling one
vehicle to carry out its end of a :class:`BeamTask` (or a :class:`SwapTask`) now, and for a
reading what became of it (:class:`Recorded`). Positions are in the mission frame (m),
times on the mission clock (s).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class BeamTask:
    """Rover ``ugv_id`` and drone ``uav_id`` measure one beam (mission frame, m)."""

    task_id: int
    batch_id: int
    ugv_id: str
    uav_id: str
    ugv_goal_m: tuple[float, float, float]
    uav_goal_m: tuple[float, float, float]
    pattern: str


@dataclass(frozen=True)
class SwapTask:
    """Drone ``uav_id`` flies home, lands and has its battery swapped; it stays landed
    until its next task (mission frame, m)."""

    task_id: int
    uav_id: str
    home_m: tuple[float, float, float]


@dataclass(frozen=True)
class Dispatch:
    """Vehicle ``vehicle_id`` should now go to its end of ``task`` (or swap its battery)."""

    vehicle_id: str
    task: BeamTask | SwapTask

    @property
    def is_swap(self) -> bool:
        return isinstance(self.task, SwapTask)

    @property
    def is_ugv(self) -> bool:
        return not self.is_swap and self.vehicle_id == self.task.ugv_id

    @property
    def goal_m(self) -> tuple[float, float, float]:
        if self.is_swap:
            return self.task.home_m
        return self.task.ugv_goal_m if self.is_ugv else self.task.uav_goal_m


@dataclass(frozen=True)
class Reading:
    """A TDLAS reading for a task, taken between the vehicles' actual poses (m) at
    mission time ``time_s``. (On the bus it travels as a ``swarm.protocol.Measurement``.)"""

    task_id: int
    ugv_m: tuple[float, float, float]
    uav_m: tuple[float, float, float]
    value: float
    time_s: float
    uav_battery_s: float | None = None
    """The drone's remaining flight time at the reading, s (None: not known)."""
    uav_path_m: tuple = ()
    """A sweep reading's drone positions at the device readings it averages ((k, 3), m, as
    reported); empty: one beam to ``uav_m``."""


@dataclass(frozen=True)
class Recorded:
    """What became of a reading: its beam number (1-based) if it was valid."""

    beam: int
    valid: bool
    n_voxels: int
    length_m: float
