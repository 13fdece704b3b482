"""The fast discrete-event simulator: the mission core driven as fast as the CPU allows.

Each (rover, drone) pair carries out its tasks one after another; the simulator computes
each move's duration with the configured time model (``sim.kinematics``), the drone's
battery swaps, and the measurement dwell, and feeds the readings of the simulated TDLAS to
:class:`swarm.mission.Mission` in the order of the mission clock.
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from dataclasses import dataclass, field

import numpy as np

from sim.kinematics import Battery, Motion, Unreachable
from sim.tdlas import SimTDLAS
from swarm.build import Setup, make_mission
from swarm.estimate import plume_error
from swarm.mission import BeamTask, Measurement

ERROR_THRESHOLDS = (0.5, 0.37, 0.3)


@dataclass
class _Vehicle:
    id: str
    pos_m: np.ndarray
    heading_rad: float = 0.0
    distance_m: float = 0.0
    free_at_s: float = 0.0


@dataclass
class _Drone(_Vehicle):
    home_m: np.ndarray = None
    battery: Battery = None
    airborne: bool = False


@dataclass(order=True)
class _Event:
    time_s: float
    seq: int
    task: BeamTask = field(compare=False)
    reached: bool = field(compare=False, default=True)


def seeded_rngs(seed: int, n: int) -> list[np.random.Generator]:
    """Independent generators for the planner, the sensor, ... from one config seed."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]


class FastSim:
    """Run one mission of ``setup`` in simulated time.

    Parameters
    ----------
    setup : swarm.build.Setup
    on_beam : callable(dict) or None
        Called with each valid beam's row (the beams.csv columns).
    on_progress : callable(beams, target, plume_error, time_s) or None
    """

    def __init__(self, setup: Setup, on_beam=None, on_progress=None, log=None):
        cfg = setup.cfg
        self.setup, self.cfg = setup, cfg
        self.on_beam, self.on_progress, self.log = on_beam, on_progress, log
        plan_rng, sensor_rng = seeded_rngs(cfg.seed, 2)
        self.mission = make_mission(setup, plan_rng)
        self.sensor = SimTDLAS(setup.world, setup.truth, cfg.reconstruction.traversal,
                               cfg.sensor.model, cfg.sensor.max_range_m, cfg.sensor.noise_std,
                               sensor_rng)
        model = cfg.time.model
        self.ugv_motion = Motion(setup.world, setup.ugv_graph, model, cfg.ugv.speed_mps,
                                 cfg.ugv.accel_mps2, cfg.ugv.turn_rate_dps, ground=True)
        self.uav_motion = Motion(setup.world, setup.uav_graph, model, cfg.uav.speed_mps,
                                 cfg.uav.accel_mps2, cfg.uav.yaw_rate_dps, ground=False)
        self.dwell_s = cfg.time.dwell_s
        self.ugvs, self.uavs = {}, {}
        for ugv_id, uav_id, g, a in setup.pairs:
            self.ugvs[ugv_id] = _Vehicle(ugv_id, np.array(g))
            self.uavs[uav_id] = _Drone(uav_id, np.array(a), home_m=np.array(a),
                                       battery=Battery(cfg.uav.flight_time_s, cfg.uav.reserve_s,
                                                       cfg.uav.swap_s))
        self._heap: list[_Event] = []
        self._seq = itertools.count()
        self.mission_time_s = 0.0
        self.plume_error = plume_error(self.mission.estimate, setup.truth)
        self.time_to_error: dict[float, float | None] = {t: None for t in ERROR_THRESHOLDS}
        self.wall_s = 0.0
        self.interrupted = False
        self._stop = False

    def request_stop(self) -> None:
        """Stop after the event being processed (safe to call from a signal handler)."""
        self._stop = True

    # -- scheduling -------------------------------------------------------------------
    def _schedule(self, task: BeamTask) -> None:
        ugv, uav = self.ugvs[task.ugv_id], self.uavs[task.uav_id]
        t0 = max(ugv.free_at_s, uav.free_at_s)
        goal_g, goal_a = np.array(task.ugv_goal_m), np.array(task.uav_goal_m)
        try:
            g_leg = self.ugv_motion.leg(ugv.pos_m, goal_g, ugv.heading_rad)
            pre_s, pre_m, start, yaw = 0.0, 0.0, uav.pos_m, uav.heading_rad
            lift = self.uav_motion.vertical_s(float(uav.home_m[2]))
            if not uav.airborne:
                pre_s, pre_m = lift, float(uav.home_m[2])
            a_leg = self.uav_motion.leg(start, goal_a, yaw, face_m=goal_g)
            back = self.uav_motion.leg(goal_a, uav.home_m, a_leg.heading_rad)
            task_s = max(g_leg.duration_s, pre_s + a_leg.duration_s) + self.dwell_s
            swap = uav.airborne and not uav.battery.affords(task_s + back.duration_s + lift)
            if swap:
                home = self.uav_motion.leg(uav.pos_m, uav.home_m, yaw)
                uav.battery.drain(home.duration_s + lift)
                uav.battery.swap()
                if self.log:
                    self.log.info("%s: battery swap at t=%.1f s (%d so far)", uav.id,
                                  t0 + home.duration_s, uav.battery.swaps)
                pre_s = home.duration_s + 2 * lift + uav.battery.swap_s
                pre_m = home.distance_m + 2 * float(uav.home_m[2])
                a_leg = self.uav_motion.leg(uav.home_m, goal_a, home.heading_rad, face_m=goal_g)
                task_s = max(g_leg.duration_s, pre_s + a_leg.duration_s) + self.dwell_s
                if not uav.battery.affords(task_s - pre_s + back.duration_s + lift + lift):
                    raise RuntimeError(f"{uav.id}: one task and the way home exceed a full "
                                       f"battery (uav.flight_time_s, uav.reserve_s)")
                uav.battery.drain(task_s - pre_s + lift)
            else:
                uav.battery.drain(task_s)
        except Unreachable as exc:
            if self.log:
                self.log.warning("task %d unreachable: %s", task.task_id, exc)
            heapq.heappush(self._heap, _Event(t0, next(self._seq), task, reached=False))
            return
        uav.airborne = True
        ugv.pos_m, ugv.heading_rad = goal_g, g_leg.heading_rad
        ugv.distance_m += g_leg.distance_m
        uav.pos_m, uav.heading_rad = goal_a, a_leg.heading_rad
        uav.distance_m += pre_m + a_leg.distance_m
        ugv.free_at_s = uav.free_at_s = t0 + task_s
        heapq.heappush(self._heap, _Event(t0 + task_s, next(self._seq), task))

    # -- main loop --------------------------------------------------------------------
    def run(self) -> dict:
        """Run to the end of the mission (or until interrupted) and return the summary."""
        t_wall = time.perf_counter()
        try:
            for task in self.mission.start():
                self._schedule(task)
            while self._heap and not self.mission.done and not self._stop:
                ev = heapq.heappop(self._heap)
                self._handle(ev)
            self.interrupted = self._stop
        except KeyboardInterrupt:
            self.interrupted = True
        finally:
            self.wall_s = time.perf_counter() - t_wall
        self.plume_error = plume_error(self.mission.estimate, self.setup.truth)
        return self.summary()

    def _handle(self, ev: _Event) -> None:
        task = ev.task
        ugv, uav = self.ugvs[task.ugv_id], self.uavs[task.uav_id]
        value = self.sensor.measure(ugv.pos_m, uav.pos_m) if ev.reached else None
        if value is None:
            new = self.mission.on_failed(task.task_id, "no line of sight" if ev.reached else "unreachable")
        else:
            m = Measurement(task.task_id, tuple(ugv.pos_m), tuple(uav.pos_m), value)
            rec, new = self.mission.on_measurement(m)
            if rec.valid:
                self._row(ev.time_s, task, rec, value, ugv, uav)
        for t in new:
            self._schedule(t)

    def _row(self, t_s, task, rec, value, ugv, uav) -> None:
        self.mission_time_s = t_s
        err = plume_error(self.mission.estimate, self.setup.truth)
        self.plume_error = err
        for thr in ERROR_THRESHOLDS:
            if self.time_to_error[thr] is None and err <= thr:
                self.time_to_error[thr] = t_s
        if self.on_beam:
            self.on_beam({
                "beam": rec.beam, "time_s": round(t_s, 3),
                "ugv_distance_m": round(ugv.distance_m, 3), "uav_distance_m": round(uav.distance_m, 3),
                "value": round(value, 6), "n_voxels": rec.n_voxels,
                "beam_length_m": round(rec.length_m, 4), "plume_error": round(err, 6),
                "pattern": task.pattern,
                "ugv_x": ugv.pos_m[0], "ugv_y": ugv.pos_m[1], "ugv_z": ugv.pos_m[2],
                "uav_x": uav.pos_m[0], "uav_y": uav.pos_m[1], "uav_z": uav.pos_m[2],
                "ugv_id": ugv.id, "uav_id": uav.id,
            })
        if self.on_progress:
            self.on_progress(rec.beam, self.cfg.beams, err, t_s)

    def summary(self) -> dict:
        cfg = self.cfg
        return {
            "name": cfg.name,
            "scenario": f"{cfg.scenario.map}/{cfg.scenario.plume}",
            "strategy": cfg.strategy.kind if cfg.strategy.kind != "pattern" else ",".join(cfg.strategy.patterns),
            "seed": cfg.seed,
            "beams": self.mission.measured,
            "beams_target": cfg.beams,
            "failed_beams": self.mission.failures,
            "plume_error": self.plume_error,
            "mission_time_s": self.mission_time_s,
            "ugv_distance_m": sum(v.distance_m for v in self.ugvs.values()),
            "uav_distance_m": sum(v.distance_m for v in self.uavs.values()),
            "battery_swaps": sum(v.battery.swaps for v in self.uavs.values()),
            "time_to_error_s": {str(k): v for k, v in self.time_to_error.items()},
            "lsqr_iterations": self.mission.recon.iterations,
            "wall_time_s": self.wall_s,
            "time_model": cfg.time.model,
            "interrupted": self.interrupted,
        }
