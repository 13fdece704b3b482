"""The fast discrete-event simulator: the mission core driven as fast as the CPU allows.

Every vehicle works through the dispatches the mission core gives it. A dispatched vehicle
moves at once (the configured time model, ``sim.kinematics``); a beam is measured once both
of its vehicles have arrived, after the dwell; then the mission core is told, and its new
dispatches are scheduled. Drones drain their battery whenever airborne (flying, hovering,
waiting) and swap at the reserve. Events are processed in mission-clock order.

With sweeps (``strategy.sweep``), the sensor also reads while the drone flies to its goal
and the rover already stands at its own: one reading per sweep window
(:func:`swarm.sensors.sweep_window_s`), each the mean of the device's readings at the
drone's true positions in that window, reported at the window's middle.
"""

from __future__ import annotations

import heapq
import itertools
import time
from dataclasses import dataclass, field

import numpy as np

from sim.gnss import pose_errors
from sim.kinematics import Battery, Motion, Trajectory, Unreachable
from sim.leaks import plume_over_time
from sim.tdlas import SimTDLAS
from swarm.build import Setup, load_truth, make_mission, seeded_rngs
from swarm.mission import Dispatch, Reading
from swarm.sensors import SPECS, line_of_sight_rate_dps, reported_path, sample_times, sweep_window_s, sweep_windows
from swarm.tally import RunTally



@dataclass
class _SimVehicle:
    id: str
    pos_m: np.ndarray
    heading_rad: float = 0.0
    distance_m: float = 0.0
    traj: Trajectory | None = None
    t0: float = 0.0

    def pose_at(self, t: float) -> tuple[np.ndarray, float]:
        if self.traj is None:
            return self.pos_m, self.heading_rad
        return self.traj.at(t - self.t0)

    def follow(self, traj: Trajectory, t0: float) -> None:
        """Start a new move at ``t0``; a move it has not finished is cut short there."""
        if self.traj is not None:
            pos, _ = self.traj.at(t0 - self.t0)
            self.distance_m -= float(np.linalg.norm(self.traj._end_m - pos))
        self.traj, self.t0 = traj, t0
        self.distance_m += traj.distance_m


@dataclass
class _SimDrone(_SimVehicle):
    home_m: np.ndarray = None
    battery: Battery = None
    airborne: bool = False
    mark_s: float = 0.0
    """Mission time up to which airborne time has been drained from the battery."""


@dataclass(order=True)
class _Event:
    time_s: float
    seq: int
    task_id: int = field(compare=False)
    reached: bool = field(compare=False, default=True)
    swapped: bool = field(compare=False, default=False)
    sweep: bool = field(compare=False, default=False)
    """A sweep window of the task ends (strategy.sweep): one reading during the drone's flight."""


class FastSim:
    """Run one mission of ``setup`` in simulated time.

    Parameters
    ----------
    setup : swarm.build.Setup
    on_beam : callable(dict) or None
        Called with each valid beam's row (the beams.csv columns).
    on_progress : callable(beams, target, plume_error, time_s) or None
    log : logging.Logger or None
    run : swarm.runlog.RunFolder or None
        Where the rows and, at the end, the estimate go.
    truth : (n_state,) or None
        The true plume the simulated sensor measures and the plume error is scored against
        (default: the config's, :func:`swarm.build.load_truth`).
    """

    def __init__(self, setup: Setup, on_beam=None, on_progress=None, log=None, run=None, truth=None):
        cfg = setup.cfg
        self.setup, self.cfg = setup, cfg
        self.truth = load_truth(setup, need="the fast simulator") if truth is None else truth
        self.on_progress, self.log = on_progress, log
        plan_rng, sensor_rng = seeded_rngs(cfg.seed, 2)
        self.mission = make_mission(setup, plan_rng)
        self.plume = plume_over_time(setup)
        """The plume of each moment, when it moves (scenario.wind); else None."""
        self.sensor = SimTDLAS(setup.world, self.truth, cfg.reconstruction.traversal,
                               cfg.sensor.model, cfg.sensor.beam_range_m, cfg.sensor.noise_std,
                               sensor_rng, cfg.sensor.spec, cfg.sensor.background_ppm, cfg.time.dwell_s,
                               self.plume)
        self.poses = pose_errors(setup)
        model = cfg.time.model
        self.ugv_motion = Motion(setup.world, setup.ugv_graph, model, cfg.ugv.speed_mps,
                                 cfg.ugv.accel_mps2, cfg.ugv.turn_rate_dps, ground=True)
        self.uav_motion = Motion(setup.world, setup.uav_graph, model, cfg.uav.speed_mps,
                                 cfg.uav.accel_mps2, cfg.uav.yaw_rate_dps, ground=False)
        self.dwell_s = cfg.time.dwell_s
        self.arrival_m = cfg.time.arrival_m
        self.ugvs = {i: _SimVehicle(i, np.array(p)) for i, p in setup.ugvs.items()}
        self.uavs = {i: _SimDrone(i, np.array(p), home_m=np.array(p),
                               battery=Battery(cfg.uav.flight_time_s, cfg.uav.reserve_s, cfg.uav.swap_s))
                     for i, p in setup.uavs.items()}
        self._arrivals: dict[int, dict[str, float]] = {}
        self._legs: dict[int, dict[str, tuple[float, float]]] = {}
        """Task -> vehicle -> (start, stop) of its move, mission s (for sweeps)."""
        self.sweep = cfg.strategy.sweep
        self._spec = SPECS[cfg.sensor.spec]
        self.sweep_window_s = sweep_window_s(cfg)
        self.track_rate_dps = cfg.sensor.track_rate_dps
        self._heap: list[_Event] = []
        self._seq = itertools.count()
        self.tally = RunTally(setup, self.mission, self.truth, run, on_beam, self.plume)
        self.wall_s = 0.0
        self.interrupted = False
        self.time_limited = False
        self._stop = False

    def request_stop(self) -> None:
        """Stop after the event being processed (safe to call from a signal handler)."""
        self._stop = True

    # -- vehicles ---------------------------------------------------------------------
    def _move_ugv(self, v: _SimVehicle, goal: np.ndarray, now: float) -> float:
        pos, heading = v.pose_at(now)
        traj = self.ugv_motion.leg(pos, goal, heading)
        v.follow(traj, now)
        return now + traj.arrival_s(self.arrival_m)

    def _move_uav(self, v: _SimDrone, goal: np.ndarray, face: np.ndarray, now: float) -> float:
        lift_m = float(v.home_m[2])
        lift = self.uav_motion.vertical_s(lift_m)
        if v.airborne:
            v.battery.drain(now - v.mark_s)  # hovered since the last event
            v.mark_s = now
            pos, heading = v.pose_at(now)
            leg = self.uav_motion.leg(pos, goal, heading, face_m=face)
            back = self.uav_motion.leg(goal, v.home_m, leg.heading_rad)
            if not v.battery.affords(leg.duration_s + self.dwell_s + back.duration_s + lift):
                now = self._swap(v, now)
        if not v.airborne:
            leg = self.uav_motion.leg(v.home_m, goal, v.heading_rad if v.traj is None else
                                      v.traj.heading_rad, face_m=face)
            back = self.uav_motion.leg(goal, v.home_m, leg.heading_rad)
            if not v.battery.affords(lift + leg.duration_s + self.dwell_s + back.duration_s + lift):
                raise RuntimeError(f"{v.id}: one task and the way home exceed a full battery "
                                   f"(uav.flight_time_s, uav.reserve_s)")
            v.battery.drain(lift)
            v.distance_m += lift_m
            now += lift
            v.airborne = True
            v.traj = None  # standing at the hover point: no unfinished move to cut short
        v.follow(leg, now)
        v.mark_s = now
        return now + leg.arrival_s(self.arrival_m)

    def _swap(self, v: _SimDrone, now: float) -> float:
        """Home, land, swap; returns when the drone stands on its pad with a full battery."""
        if v.airborne:
            v.battery.drain(now - v.mark_s)
            pos, heading = v.pose_at(now)
            home = self.uav_motion.leg(pos, v.home_m, heading)
            v.follow(home, now)
            lift = self.uav_motion.vertical_s(float(v.home_m[2]))
            v.battery.drain(home.duration_s + lift)
            v.distance_m += float(v.home_m[2])
            v.airborne = False
            now += home.duration_s + lift
        v.battery.swap()
        self.tally.swapped()
        if self.log:
            self.log.info("%s: battery swap at t=%.1f s (%d so far)", v.id, now, v.battery.swaps)
        return now + v.battery.swap_s

    def _dispatch(self, d: Dispatch, now: float) -> None:
        task = d.task
        v = self.ugvs[d.vehicle_id] if d.is_ugv else self.uavs[d.vehicle_id]
        if d.is_swap:
            ready = self._swap(v, now)
            self.tally.odometer(v.id, v.distance_m)
            heapq.heappush(self._heap, _Event(ready, next(self._seq), task.task_id, swapped=True))
            return
        try:
            if d.is_ugv:
                arrive = self._move_ugv(v, np.array(task.ugv_goal_m), now)
            else:
                arrive = self._move_uav(v, np.array(task.uav_goal_m), np.array(task.ugv_goal_m), now)
        except Unreachable as exc:
            self.tally.odometer(v.id, v.distance_m)
            if self.log:
                self.log.warning("task %d: %s unreachable: %s", task.task_id, d.vehicle_id, exc)
            self._arrivals.pop(task.task_id, None)
            self._legs.pop(task.task_id, None)
            heapq.heappush(self._heap, _Event(now, next(self._seq), task.task_id, reached=False))
            return
        self.tally.odometer(v.id, v.distance_m)  # as it will be on arrival: the leg is under way
        arr = self._arrivals.setdefault(task.task_id, {})
        arr[d.vehicle_id] = arrive
        if self.sweep:
            self._legs.setdefault(task.task_id, {})[d.vehicle_id] = (v.t0, v.t0 + v.traj.duration_s)
        if len(arr) == 2:
            reading_s = max(arr.values()) + self.dwell_s
            heapq.heappush(self._heap, _Event(reading_s, next(self._seq), task.task_id))
            if self.sweep:
                self._schedule_sweep(task, reading_s)

    def _schedule_sweep(self, task, reading_s: float) -> None:
        """Sweep windows from the rover's stop (or the drone's start, if later) to the drone's
        stop (or the task's reading, if sooner)."""
        legs = self._legs.get(task.task_id, {})
        _, rover_stop = legs[task.ugv_id]
        drone_start, drone_stop = legs[task.uav_id]
        for t in sweep_windows(max(rover_stop, drone_start), min(drone_stop, reading_s), self.sweep_window_s):
            heapq.heappush(self._heap, _Event(float(t), next(self._seq), task.task_id, sweep=True))

    def _sweep_reading(self, ev: _Event) -> None:
        """One sweep window's reading (module docstring)."""
        if ev.task_id not in self._legs:
            return  # the task's own reading came first
        task = self.mission.task(ev.task_id)
        ugv, uav = self.ugvs[task.ugv_id], self.uavs[task.uav_id]
        w = self.sweep_window_s
        rover, _ = ugv.pose_at(ev.time_s)
        times = sample_times(ev.time_s, w, self._spec)
        samples = np.array([uav.pose_at(t)[0] for t in times])
        if line_of_sight_rate_dps(rover, uav.pose_at(ev.time_s - w)[0], uav.pose_at(ev.time_s)[0], w) \
                > self.track_rate_dps:
            self.tally.invalid("lost_track")
            return
        value, cause = self.sensor.read_window(rover, samples, ev.time_s)
        if value is None:
            self.tally.invalid(cause)
            return
        mid, _ = uav.pose_at(ev.time_s - 0.5 * w)
        # reported at the GNSS poses (sim/gnss.py; a flying drone's jitter is left out)
        rep_rover = rover + self.poses.gnss_error(task.ugv_id, ev.time_s) if self.poses.enabled else rover
        rep_mid = mid + self.poses.gnss_error(task.uav_id, ev.time_s) if self.poses.enabled else mid
        m = Reading(ev.task_id, tuple(rep_rover), tuple(rep_mid), value, ev.time_s,
                    uav_path_m=reported_path(samples, mid, rep_mid))
        rec = self.mission.record(m)
        if rec.valid:
            self.tally.beam(rec, m, "sweep", task.ugv_id, task.uav_id,
                            (rover, mid) if self.poses.enabled else None)
            if self.on_progress:
                self.on_progress(rec.beam, self.cfg.beams, self.tally.plume_error, ev.time_s)

    # -- main loop --------------------------------------------------------------------
    def run(self) -> dict:
        """Run to the end of the mission (or until stopped) and return the summary."""
        t_wall = time.perf_counter()
        try:
            for d in self.mission.start():
                self._dispatch(d, 0.0)
            budget = self.cfg.max_mission_time_s
            while self._heap and not self.mission.done and not self._stop:
                if budget is not None and self._heap[0].time_s > budget:
                    self.time_limited = True
                    break
                self._handle(heapq.heappop(self._heap))
            self.interrupted = self._stop
        except KeyboardInterrupt:
            self.interrupted = True
        finally:
            self.wall_s = time.perf_counter() - t_wall
        return self.tally.summary(self.wall_s, self.interrupted, time_limited=self.time_limited)

    def _handle(self, ev: _Event) -> None:
        t = ev.time_s
        if ev.sweep:
            self._sweep_reading(ev)
            return
        if ev.swapped:
            for d in self.mission.on_swapped(ev.task_id, t):
                self._dispatch(d, t)
            return
        self._arrivals.pop(ev.task_id, None)
        self._legs.pop(ev.task_id, None)
        task = self.mission.task(ev.task_id)
        ugv, uav = self.ugvs[task.ugv_id], self.uavs[task.uav_id]
        ugv.pos_m, ugv.heading_rad = ugv.pose_at(t)
        uav.pos_m, uav.heading_rad = uav.pose_at(t)
        # the beam's true ends, which the sensor measures between, and the reported ones
        true_ugv, true_uav, ugv_m, uav_m = self.poses.beam(task.ugv_id, task.uav_id, ugv.pos_m, uav.pos_m, t)
        value, cause = self.sensor.read(true_ugv, true_uav, t) if ev.reached else (None, None)
        if ev.reached:
            uav.battery.drain(t - uav.mark_s)  # flying the rest, hovering, measuring
            uav.mark_s = t
        if value is None:
            if cause is not None:
                self.tally.invalid(cause)
            new = self.mission.on_failed(ev.task_id, t, cause or "unreachable")
        else:
            m = Reading(ev.task_id, tuple(ugv_m), tuple(uav_m), value, t, uav.battery.remaining_s)
            rec, new = self.mission.on_measurement(m)
            if rec.valid:
                self.tally.beam(rec, m, task.pattern, task.ugv_id, task.uav_id,
                                (true_ugv, true_uav) if self.poses.enabled else None)
                if self.on_progress:
                    self.on_progress(rec.beam, self.cfg.beams, self.tally.plume_error, t)
        for d in new + self.mission.plan_ahead():
            self._dispatch(d, t)
