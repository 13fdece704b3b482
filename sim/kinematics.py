"""Vehicle motion time models and the drone's battery (simulation).

Two time models (config ``time.model``):

* ``thesis``: length of the A* grid path divided by the vehicle's speed (docs/method.md §7);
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

import numpy as np

from swarm.plan.paths import GridGraph
from swarm.world import World


class Trajectory:
    """A timed move: straight phases (trapezoidal speed, or constant speed) and turns.

    ``at(t)`` gives the pose ``t`` seconds after the start; the vehicle starts and ends at
    rest. Built by :meth:`Motion.leg`; the fast simulator and the simulated drivers both
    follow it, so they move alike.

    Attributes
    ----------
    duration_s : float
        Until the vehicle stands at the goal facing its final heading.
    distance_m : float
        Length travelled.
    heading_rad : float
        Final heading (rover: direction of travel; drone: yaw, facing the rover).
    """

    def __init__(self, start_m, heading_rad: float, speed_mps: float, accel_mps2: float | None):
        self.start_m = np.asarray(start_m, float)
        self.h0 = heading_rad
        self.speed, self.accel = speed_mps, accel_mps2
        self._phases: list[tuple] = []  # (t0, t1, kind, p0, p1, h0, h1, length)
        self.duration_s = 0.0
        self.distance_m = 0.0
        self.heading_rad = heading_rad
        self._end_m = self.start_m.copy()
        self._yaw: tuple | None = None  # (h0, h1, duration): drone yaw, concurrent with flight

    def _move_time(self, length: float) -> float:
        if self.accel is None:
            return length / self.speed
        return trapezoid_s(length, self.speed, self.accel)

    def turn(self, heading_rad: float, rate_rps: float) -> None:
        dh = wrap_rad(heading_rad - self.heading_rad)
        if abs(dh) < 1e-12:
            return
        t = abs(dh) / rate_rps
        self._phases.append((self.duration_s, self.duration_s + t, "turn", self._end_m, self._end_m,
                             self.heading_rad, self.heading_rad + dh, 0.0))
        self.duration_s += t
        self.heading_rad = heading_rad

    def move(self, to_m) -> None:
        to_m = np.asarray(to_m, float)
        length = float(np.linalg.norm(to_m - self._end_m))
        if length < 1e-12:
            return
        t = self._move_time(length)
        self._phases.append((self.duration_s, self.duration_s + t, "move", self._end_m, to_m,
                             self.heading_rad, self.heading_rad, length))
        self.duration_s += t
        self.distance_m += length
        self._end_m = to_m

    def yaw_to(self, heading_rad: float, rate_rps: float) -> None:
        """Drone: yaw to ``heading_rad`` while flying; waits at the end if it takes longer."""
        dh = wrap_rad(heading_rad - self.h0)
        t = abs(dh) / rate_rps
        self._yaw = (self.h0, self.h0 + dh, t)
        self.heading_rad = heading_rad
        self.duration_s = max(self.duration_s, t)

    def _s(self, tau: np.ndarray, length: float, t_total: float) -> np.ndarray:
        """Distance along a straight phase ``tau`` s after its start."""
        if self.accel is None:
            return np.clip(tau * self.speed, 0, length)
        a, v = self.accel, self.speed
        if length <= v * v / a:  # triangle
            th = t_total / 2
            up = 0.5 * a * np.minimum(tau, th) ** 2
            down = np.clip(tau - th, 0, th)
            vpk = a * th
            return np.clip(up + vpk * down - 0.5 * a * down ** 2, 0, length)
        ta = v / a
        cruise_t = t_total - 2 * ta
        s1 = 0.5 * a * np.minimum(tau, ta) ** 2
        s2 = v * np.clip(tau - ta, 0, cruise_t)
        d = np.clip(tau - ta - cruise_t, 0, ta)
        s3 = v * d - 0.5 * a * d ** 2
        return np.clip(s1 + s2 + s3, 0, length)

    def positions(self, t_s) -> np.ndarray:
        """Positions (len(t_s), 3) at times after the start (clipped to the trajectory)."""
        t = np.atleast_1d(np.asarray(t_s, float))
        out = np.repeat(self.start_m[None], len(t), axis=0)
        for t0, t1, kind, p0, p1, h0, h1, length in self._phases:
            if kind != "move":
                continue
            m = t >= t0
            frac = self._s(np.clip(t[m] - t0, 0, t1 - t0), length, t1 - t0) / length
            out[m] = p0 + frac[:, None] * (p1 - p0)
        return out

    def heading(self, t_s: float) -> float:
        if self._yaw is not None:
            h0, h1, dur = self._yaw
            f = 1.0 if dur <= 0 else min(max(t_s / dur, 0.0), 1.0)
            return wrap_rad(h0 + f * (h1 - h0))
        h = self.h0
        for t0, t1, kind, p0, p1, ha, hb, _ in self._phases:
            if t_s < t0:
                break
            if kind == "turn":
                f = min((t_s - t0) / (t1 - t0), 1.0)
                h = ha + f * (hb - ha)
            else:
                h = hb
        return wrap_rad(h)

    def at(self, t_s: float) -> tuple[np.ndarray, float]:
        """Pose (position (3,), heading) ``t_s`` seconds after the start."""
        pos = self.start_m
        for t0, t1, kind, p0, p1, _, _, length in self._phases:
            if kind != "move" or t_s < t0:
                continue
            if t_s >= t1:
                pos = p1
            else:
                frac = float(self._s(np.array([t_s - t0]), length, t1 - t0)[0]) / length
                pos = p0 + frac * (p1 - p0)
        return np.array(pos, float), self.heading(t_s)

    def _time_at(self, s: float, length: float, t_total: float) -> float:
        """Inverse of :meth:`_s`: time into a straight phase at which ``s`` m are covered."""
        if self.accel is None:
            return s / self.speed
        a, v = self.accel, self.speed
        if length <= v * v / a:  # triangle
            if s <= length / 2:
                return math.sqrt(2 * s / a)
            return t_total - math.sqrt(2 * (length - s) / a)
        s_ramp = v * v / (2 * a)
        if s <= s_ramp:
            return math.sqrt(2 * s / a)
        if s <= length - s_ramp:
            return v / a + (s - s_ramp) / v
        return t_total - math.sqrt(2 * max(length - s, 0.0) / a)

    def arrival_s(self, tolerance_m: float) -> float:
        """First time the vehicle is within ``tolerance_m`` of the goal (and done yawing)."""
        yaw_done = self._yaw[2] if self._yaw is not None else 0.0
        if tolerance_m <= 0 or self.duration_s == 0:
            return self.duration_s
        moves = [p for p in self._phases if p[2] == "move"]
        if not moves:
            return float(max(0.0, yaw_done))
        t0, t1, _, p0, p1, _, _, length = moves[-1]
        # the last leg runs straight into the goal; earlier ones stay outside the tolerance
        earlier = [self.start_m] + [m[4] for m in moves[:-1]]
        if length >= tolerance_m and all(np.linalg.norm(p - self._end_m) > tolerance_m for p in earlier):
            first = t0 + self._time_at(length - tolerance_m, length, t1 - t0)
        else:  # the path passes near the goal before its last leg: sample it
            ts = np.append(np.arange(0.0, self.duration_s, 0.01), self.duration_s)
            d = np.linalg.norm(self.positions(ts) - self._end_m, axis=1)
            first = ts[int(np.argmax(d <= tolerance_m))]
        return float(max(first, yaw_done))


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

    def leg(self, start_m, goal_m, heading_rad: float, face_m=None) -> Trajectory:
        """The move from ``start_m`` to ``goal_m`` (metres), starting and ending at rest.

        ``face_m``: for the drone, the point to face on arrival (the rover).
        """
        start_m, goal_m = np.asarray(start_m, float), np.asarray(goal_m, float)
        if self.model == "thesis":
            nodes, length = self.graph.astar(self.node(start_m), self.node(goal_m))
            if not nodes:
                raise Unreachable(f"no path from {np.round(start_m, 2)} to {np.round(goal_m, 2)}")
            traj = Trajectory(start_m, heading_rad, self.speed, None)
            for p in self._as_3d(self.graph.positions_m(nodes), start_m)[1:]:
                traj.move(p)
            traj.move(goal_m)
            return traj
        pts = self._as_3d(self.path(start_m, goal_m), start_m)
        pts[0], pts[-1] = start_m, goal_m
        traj = Trajectory(start_m, heading_rad, self.speed, self.accel)
        for p in pts[1:]:
            if self.ground:
                d = p - traj._end_m
                if np.hypot(d[0], d[1]) > 1e-12:
                    traj.turn(math.atan2(d[1], d[0]), self.turn_rate)
            traj.move(p)
        if not self.ground:
            heading = heading_rad
            if face_m is not None:
                dx, dy = face_m[0] - goal_m[0], face_m[1] - goal_m[1]
                if math.hypot(dx, dy) > 1e-9:
                    heading = math.atan2(dy, dx)
            traj.yaw_to(heading, self.turn_rate)
        return traj

    def _as_3d(self, pts: np.ndarray, start_m: np.ndarray) -> np.ndarray:
        if pts.shape[1] == 3:
            return pts.copy()
        return np.c_[pts, np.full(len(pts), start_m[2])]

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
