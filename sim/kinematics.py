"""Vehicle motion time models and the drone's battery (simulation).

Two time models (config ``time.model``):

* ``thesis``: length of the A* grid path divided by the vehicle's speed (THESIS.md §7);
  the slower vehicle sets the pace of each move.
* ``kinematic``: the A* path is string-pulled so that straight segments are travelled
  straight; each segment is a trapezoidal speed profile with the vehicle's acceleration
  and deceleration limits, stopping at each corner. The rover (differential drive, cannot
  move sideways) first turns on the spot at its turn rate to face each segment. The drone
  yaws to face the rover while it flies (the longer of the two counts).

Take-off and landing are vertical legs between the ground and the drone's lowest layer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.plan.paths import GridGraph
from swarm.world import World


@dataclass(frozen=True)
class Leg:
    """One move: how long it takes, how far it goes, where the vehicle then points."""

    duration_s: float
    distance_m: float
    heading_rad: float


def trapezoid_s(length_m: float, speed_mps: float, accel_mps2: float) -> float:
    """Time to travel ``length_m`` from rest to rest with speed and acceleration limits."""
    if length_m <= 0:
        return 0.0
    if length_m <= speed_mps ** 2 / accel_mps2:
        return 2.0 * math.sqrt(length_m / accel_mps2)
    return length_m / speed_mps + speed_mps / accel_mps2


def wrap_rad(a: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


class Motion:
    """Move times for one vehicle kind on its grid graph.

    Parameters
    ----------
    world : World
    graph : GridGraph
        2-D ground graph (rover) or 3-D air graph (drone).
    model : {"thesis", "kinematic"}
    speed_mps, accel_mps2 : float
    turn_rate_dps : float
        Rover: turn on the spot rate. Drone: yaw rate.
    ground : bool
        True for the rover (turns before driving), False for the drone (yaws in flight).
    """

    def __init__(self, world: World, graph: GridGraph, model: str, speed_mps: float,
                 accel_mps2: float, turn_rate_dps: float, ground: bool):
        self.world, self.graph, self.model = world, graph, model
        self.speed, self.accel = speed_mps, accel_mps2
        self.turn_rate = math.radians(turn_rate_dps)
        self.ground = ground

    def node(self, xyz_m) -> int:
        ijk = self.world.voxel_of(np.asarray(xyz_m, float))
        idx = (ijk[1], ijk[0]) if self.ground else (ijk[2], ijk[1], ijk[0])
        return self.graph.node(idx)

    def path(self, start_m, goal_m) -> np.ndarray:
        """Waypoints (K, 2 or 3) in metres the vehicle follows under this model."""
        nodes, length = self.graph.astar(self.node(start_m), self.node(goal_m))
        if not nodes:
            raise Unreachable(f"no path from {np.round(start_m, 2)} to {np.round(goal_m, 2)}")
        if self.model == "kinematic":
            nodes = self.graph.smooth(nodes)
        return self.graph.positions_m(nodes)

    def leg(self, start_m, goal_m, heading_rad: float, face_m=None) -> Leg:
        """Move from ``start_m`` to ``goal_m`` (voxel centres, metres).

        ``face_m``: for the drone, the point to face on arrival (the rover).
        """
        start_m, goal_m = np.asarray(start_m, float), np.asarray(goal_m, float)
        if self.model == "thesis":
            nodes, length = self.graph.astar(self.node(start_m), self.node(goal_m))
            if not nodes:
                raise Unreachable(f"no path from {np.round(start_m, 2)} to {np.round(goal_m, 2)}")
            return Leg(length / self.speed, length, heading_rad)
        pts = self.path(start_m, goal_m)
        seg = np.diff(pts, axis=0)
        lengths = np.linalg.norm(seg, axis=1)
        t_move = sum(trapezoid_s(float(L), self.speed, self.accel) for L in lengths)
        heading = heading_rad
        if self.ground:
            t_turn = 0.0
            for d in seg:
                target = math.atan2(d[1], d[0])
                t_turn += abs(wrap_rad(target - heading)) / self.turn_rate
                heading = target
            return Leg(t_move + t_turn, float(lengths.sum()), heading)
        if face_m is not None:
            dx, dy = face_m[0] - goal_m[0], face_m[1] - goal_m[1]
            if math.hypot(dx, dy) > 1e-9:
                heading = math.atan2(dy, dx)
        t_yaw = abs(wrap_rad(heading - heading_rad)) / self.turn_rate
        return Leg(max(t_move, t_yaw), float(lengths.sum()), heading)

    def vertical_s(self, height_m: float) -> float:
        """Take-off or landing over ``height_m``."""
        if self.model == "thesis":
            return height_m / self.speed
        return trapezoid_s(height_m, self.speed, self.accel)


class Unreachable(RuntimeError):
    """No free path between two positions."""


class Battery:
    """Flight-time budget of a drone: drains while airborne, refilled by a swap.

    Parameters
    ----------
    flight_time_s : float or None
        Full battery; None for unlimited.
    reserve_s : float
        Flight time kept for the way home: a task that would dip below it goes after a swap.
    swap_s : float
        Time on the ground for a swap.
    """

    def __init__(self, flight_time_s: float | None, reserve_s: float, swap_s: float):
        self.capacity_s = math.inf if flight_time_s is None else float(flight_time_s)
        self.reserve_s, self.swap_s = float(reserve_s), float(swap_s)
        self.used_s = 0.0
        self.swaps = 0

    @property
    def remaining_s(self) -> float:
        return self.capacity_s - self.used_s

    def affords(self, airborne_s: float) -> bool:
        """Whether ``airborne_s`` more seconds keep the battery at or above the reserve."""
        return self.remaining_s - airborne_s >= self.reserve_s

    def drain(self, airborne_s: float) -> None:
        self.used_s += airborne_s

    def swap(self) -> None:
        self.used_s = 0.0
        self.swaps += 1
