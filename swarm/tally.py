"""The run tally: one bookkeeping for the fast simulator and the runtime.

Both drivers of the mission core (``sim.fastsim`` and ``agents.allocator``) keep their
figures here, so that ``beams.csv`` and ``summary.json`` mean the same in both by
construction:

* a ``beams.csv`` row for every valid beam (:meth:`RunTally.beam`): the reading's poses and
  value, the beam's voxels and length, the plume error after it (when the truth is known)
  and both vehicles' odometers;
* odometers as the vehicles report them at arrival (:meth:`RunTally.odometer`): the fast
  simulator when it sends a vehicle on its way, a vehicle agent in its ``Status``;
* battery swaps, whoever ordered them;
* the mission time of the last beam and when the plume error first reached each of
  :data:`ERROR_THRESHOLDS`;
* the summary (:meth:`RunTally.summary`), to which a driver adds only what is its own.
"""

from __future__ import annotations

import numpy as np

from swarm.estimate import plume_error
from swarm.world import UNITS

ERROR_THRESHOLDS = (0.5, 0.37, 0.3, 0.2, 0.1)
"""Plume errors whose first crossing time summary.json reports (time_to_error_s)."""
MARKED_THRESHOLDS = ERROR_THRESHOLDS[:3]
"""The ones the plots and the viewer mark with a line (0.5, 0.37, 0.3)."""
PLUME_VOXEL = 0.01
"""A voxel holds gas, for ``coverage_2std_plume``, where the truth exceeds this fraction of
its peak: elsewhere the non-negative estimate is often exactly 0, which any std covers."""


def plume_voxels(truth: np.ndarray) -> np.ndarray:
    """Where ``truth`` (any shape; NaN: inside obstacles) holds gas, above :data:`PLUME_VOXEL`
    of its peak (bool, the same shape)."""
    with np.errstate(invalid="ignore"):
        return truth > PLUME_VOXEL * float(np.nanmax(truth))


def coverage_2std(estimate: np.ndarray, truth: np.ndarray, std: np.ndarray) -> tuple[float, float | None]:
    """The fractions of voxels whose estimate lies within 2 std of the truth: of all (the
    voxels where all three are finite) and of those holding gas (:func:`plume_voxels`;
    None without any). Arrays of one shape, concentration."""
    known = np.isfinite(estimate) & np.isfinite(truth) & np.isfinite(std)
    inside = np.abs(estimate - truth) <= 2.0 * std
    plume = known & plume_voxels(truth)
    return float(np.mean(inside[known])), float(np.mean(inside[plume])) if plume.any() else None


class RunTally:
    """The figures of one run of ``mission``.

    Parameters
    ----------
    setup : swarm.build.Setup
    mission : swarm.mission.Mission
    truth : (n_state,) or None
        The true plume, for the plume error (None: not known, as in the field).
    run : swarm.runlog.RunFolder or None
        Where the rows go (and the estimate with each, for the recording).
    on_beam : callable(dict) or None
        Also called with each row.
    plume : object with ``at(t_s)`` and ``mean_until(t_s)``, or None
        A plume that moves (``sim.leaks.MeanderingPlume``): the error is then scored
        against its mean over the mission so far, and each row also gets the error against
        the plume of its moment (``plume_error_now``).
    """

    def __init__(self, setup, mission, truth: np.ndarray | None = None, run=None, on_beam=None, plume=None):
        self.cfg, self.mission, self.truth, self.run, self.on_beam = setup.cfg, mission, truth, run, on_beam
        self.plume = plume if truth is not None else None
        if run is not None and not run.resumed:
            for message in setup.warnings:
                run.warn(message)
        self.ugv_ids, self.uav_ids = list(setup.ugvs), list(setup.uavs)
        self.odometers = {vid: 0.0 for vid in self.ugv_ids + self.uav_ids}
        """Vehicle id -> distance travelled as last reported, m."""
        self.battery_swaps = 0
        self.mission_time_s = 0.0
        """Mission time of the latest beam, s."""
        self.plume_error = self.error(0.0)
        self.time_to_error: dict[float, float | None] = {t: None for t in ERROR_THRESHOLDS}
        self.readings_invalid: dict[str, int] = {}
        """Cause -> readings that did not enter the estimate (swarm.sensors.INVALID_CAUSES)."""

    def scored(self, t_s: float) -> np.ndarray | None:
        """The truth the estimate is scored against at mission time ``t_s``: the plume, or
        the moving plume's mean over [0, t_s] (None without the truth)."""
        return self.truth if self.plume is None else self.plume.mean_until(t_s)

    def error(self, t_s: float | None = None) -> float | None:
        """The plume error of the current estimate at ``t_s`` (default: the latest beam's
        time; None without the truth)."""
        truth = self.scored(self.mission_time_s if t_s is None else t_s)
        return None if truth is None else plume_error(self.mission.estimate, truth)

    def odometer(self, vehicle_id: str, distance_m: float) -> None:
        """A vehicle reports its odometer (at arrival, or after a swap), m."""
        self.odometers[vehicle_id] = float(distance_m)

    def invalid(self, cause: str) -> None:
        """A reading was invalid (``cause``: one of swarm.sensors.INVALID_CAUSES)."""
        self.readings_invalid[cause] = self.readings_invalid.get(cause, 0) + 1

    def swapped(self) -> None:
        """A drone's battery was swapped (ordered by the core, or by its own rule)."""
        self.battery_swaps += 1

    def _at(self, t_s: float, err: float | None) -> None:
        self.mission_time_s = max(self.mission_time_s, t_s)
        if err is None:
            return
        for thr in ERROR_THRESHOLDS:
            if self.time_to_error[thr] is None and err <= thr:
                self.time_to_error[thr] = t_s

    def beam(self, rec, reading, pattern: str, ugv_id: str, uav_id: str, true_m=None) -> dict:
        """The row of a valid beam (``rec``: its :class:`swarm.mission.Recorded`, ``reading``:
        its :class:`swarm.mission.Reading`, at the reported poses), written to the run
        folder; returns it. ``true_m``: (rover, drone) true positions where a simulation
        gives the vehicles pose errors (the ``true_*`` columns)."""
        t_s = reading.time_s
        err = self.error(max(t_s, self.mission_time_s))
        self.plume_error = err
        self._at(t_s, err)
        ugv_m, uav_m = reading.ugv_m, reading.uav_m
        row = {
            "beam": rec.beam, "time_s": round(t_s, 3),
            "ugv_distance_m": round(self.odometers[ugv_id], 3), "uav_distance_m": round(self.odometers[uav_id], 3),
            "value": round(reading.value, 6), "n_voxels": rec.n_voxels,
            "beam_length_m": round(rec.length_m, 4), "plume_error": "" if err is None else round(err, 6),
            "pattern": pattern,
            "ugv_x": float(ugv_m[0]), "ugv_y": float(ugv_m[1]), "ugv_z": float(ugv_m[2]),
            "uav_x": float(uav_m[0]), "uav_y": float(uav_m[1]), "uav_z": float(uav_m[2]),
            "ugv_id": ugv_id, "uav_id": uav_id,
        }
        if self.plume is not None:
            row["plume_error_now"] = round(plume_error(self.mission.estimate, self.plume.at(t_s)), 6)
        if true_m is not None:
            for who, pos in zip(("ugv", "uav"), true_m):
                row.update({f"true_{who}_{a}": round(float(c), 4) for a, c in zip("xyz", pos)})
        if self.run is not None:
            self.run.beam(row, self.mission.estimate)
        if self.on_beam is not None:
            self.on_beam(row)
        return row

    def resume(self, rows: list[dict]) -> None:
        """Rows a previous allocator of this run wrote (a restarted allocator)."""
        for r in rows:
            self._at(float(r["time_s"]), float(r["plume_error"]) if r["plume_error"] != "" else None)

    def summary(self, wall_s: float, interrupted: bool, **extra) -> dict:
        """summary.json: the figures both drivers report, then ``extra``, then whether the
        run was interrupted. Also saves the final estimate into the run folder."""
        cfg, m = self.cfg, self.mission
        if m.measured:
            m.solve()   # a run stopped by its time budget has readings since the last refresh
        self.plume_error = self.error()
        self._at(self.mission_time_s, self.plume_error)
        truth = self.scored(self.mission_time_s)
        std = m.recon.std() if hasattr(m.recon, "std") and m.measured else None
        if self.run is not None:
            self.run.save_estimate(m.world, m.estimate, truth, std)
        coverage = coverage_plume = None
        if std is not None and truth is not None:
            coverage, coverage_plume = coverage_2std(m.estimate, truth, std)
        return {
            "name": cfg.name,
            "scenario": cfg.scenario.map if cfg.scenario.plume is None else f"{cfg.scenario.map}/{cfg.scenario.plume}",
            "strategy": cfg.strategy.kind if cfg.strategy.kind != "pattern" else ",".join(cfg.strategy.patterns),
            "mode": cfg.swarm.mode,
            "ugvs": len(self.ugv_ids),
            "uavs": len(self.uav_ids),
            "seed": cfg.seed,
            "beams": m.measured,
            "beams_target": cfg.beams,
            "failed_beams": m.failures,
            "plume_error": self.plume_error,
            "mission_time_s": self.mission_time_s,
            "ugv_distance_m": sum(self.odometers[v] for v in self.ugv_ids),
            "uav_distance_m": sum(self.odometers[v] for v in self.uav_ids),
            "battery_swaps": self.battery_swaps,
            "time_to_error_s": {str(k): v for k, v in self.time_to_error.items()},
            "lsqr_iterations": m.recon.iterations,
            "wall_time_s": wall_s,
            "time_model": cfg.time.model,
            "coverage_2std": coverage,
            "coverage_2std_plume": coverage_plume,
            "noise_sigma": _finite(getattr(m.recon, "sigma", None)),
            "readings_invalid": dict(sorted(self.readings_invalid.items())),
            "sensor_spec": cfg.sensor.spec,
            "noise_std": cfg.sensor.noise_std,
            "background_ppm": m.background.ppm,
            "units": UNITS,
            **extra,
            "interrupted": interrupted,
        }


def _finite(v) -> float | None:
    return float(v) if v is not None and np.isfinite(v) else None
