"""Allocation: which rover and which drone measure a planned beam.

Every mode gives each beam to the rover-drone combination estimated to complete it first,
with the thesis time estimate (geodesic distance / speed, :class:`swarm.plan.strategies.Travel`)
from where the vehicles will be after their queues, and the drone's battery
(:mod:`swarm.mission.battery`). Ties go to the vehicles that get there soonest, which
spreads a free swarm's drones. What differs by mode (``swarm.mode``) is one class each,
chosen once (:data:`ALLOCATIONS`):

* :class:`Pairs`: fixed (rover, drone) pairs over the whole area; one planner.
* :class:`Sections`: one section of the area per fixed pair; each rover's batches come
  from its section's planner and go to its own pair only.
* :class:`Free`: any rover with any drone; drones swap early one at a time, and an idle
  drone may take over a busy one's task (:mod:`swarm.mission.takeover`).

Outside sections, a beam end already claimed by a vehicle's pending task stays with that
vehicle, so two drones are never sent to the same point at once.
"""

from __future__ import annotations

import numpy as np

from swarm.mission.battery import BatteryPolicy
from swarm.mission.events import Dispatch
from swarm.mission.fleet import Estimate, Fleet, VehiclePlan
from swarm.mission.takeover import take_over
from swarm.plan.strategies import PlannedBeam, Travel


class Allocation:
    """Fixed pairs over the whole area (``pairs``), and what every mode shares.

    Parameters
    ----------
    fleet : Fleet
    planners : dict
        ``{ugv_id: planner}`` for sections, else ``{None: planner}``.
    pairs : list of (ugv_id, uav_id)
        Fixed pairs (empty in a free swarm).
    travel : Travel
    dwell_s : float
        Time per reading, for the estimates.
    battery : BatteryPolicy
    """

    one_at_a_time_swaps = False
    """Drones swap early, one at a time, so that the others cover for the one swapping."""

    def __init__(self, fleet: Fleet, planners: dict, pairs: list[tuple[str, str]], travel: Travel,
                 dwell_s: float, battery: BatteryPolicy):
        self.fleet, self.planners, self.pairs = fleet, planners, list(pairs)
        self.travel, self.dwell_s, self.battery = travel, dwell_s, battery

    def _all_combos(self) -> list[tuple[str, str]]:
        return list(self.pairs)

    def combos(self) -> list[tuple[str, str]]:
        """(rover, drone) combinations that may measure, lost vehicles left out."""
        lost = self.fleet.lost
        return [(g, a) for g, a in self._all_combos() if g not in lost and a not in lost]

    def planner(self, ugv_id: str):
        """The planner that plans the batches of rover ``ugv_id``."""
        return self.planners.get(None)

    def candidates(self, beam: PlannedBeam, planning_ugv: str) -> list[tuple[str, str]]:
        """The combinations that may measure a beam rover ``planning_ugv`` planned."""
        combos = self.combos()
        # a point already claimed by one vehicle stays with it (no two drones at one point)
        for goal, kind in ((beam.uav_m, 1), (beam.ugv_m, 0)):
            owner = self.fleet.owner(goal, kind)
            if owner is not None:
                combos = [c for c in combos if c[kind] == owner] or combos
        return combos

    def idle_drone(self, drone: VehiclePlan) -> Dispatch | None:
        """Work for a drone with nothing queued, beyond its queue (none here)."""
        return None

    def estimate(self, ugv: VehiclePlan, uav: VehiclePlan, beam: PlannedBeam) -> Estimate:
        """When rover ``ugv`` and drone ``uav`` would complete ``beam`` after their queues."""
        now = self.fleet.now_s
        t_g = max(ugv.plan_free_s, now) + self.travel.ugv_s(ugv.plan_pos_m, beam.ugv_m)
        return self.battery.estimate(uav, max(uav.plan_free_s, now), t_g, beam.uav_m)

    def assign(self, beam: PlannedBeam, planning_ugv: str, planned_uav: str | None = None) -> bool:
        """Queue ``beam`` for the combination that completes it first; False if none may.

        A beam planned as part of a path for rover ``planning_ugv`` and drone
        ``planned_uav`` goes to them whenever they may measure it: the planner counted its
        seconds, and its sweep, from where that path left them. Given to the pair that
        would complete it first instead, the 4 + 4 free swarm measured 45 % fewer sweep
        readings than 4 fixed pairs (docs/results.md)."""
        best, best_key = None, (np.inf, np.inf)
        vehicles = self.fleet.vehicles
        combos = self.candidates(beam, planning_ugv)
        if (planning_ugv, planned_uav) in combos:
            combos = [(planning_ugv, planned_uav)]
        for g_id, a_id in combos:
            est = self.estimate(vehicles[g_id], vehicles[a_id], beam)
            # earliest completion first; among equals, the vehicles that get there soonest
            key = (round(est.done_s, 6), est.ugv_s + est.uav_s)
            if key < best_key:
                best, best_key, best_est = (g_id, a_id), key, est
        if best is None:
            return False
        self.fleet.queue(beam, *best, best_est)
        return True


class Pairs(Allocation):
    """Fixed (rover, drone) pairs over the whole area."""


class Sections(Allocation):
    """One section per fixed pair: a rover's batches come from its section's planner and
    go to its own pair only."""

    def planner(self, ugv_id: str):
        return self.planners.get(ugv_id)

    def candidates(self, beam: PlannedBeam, planning_ugv: str) -> list[tuple[str, str]]:
        return [c for c in self.combos() if c[0] == planning_ugv]


class Free(Allocation):
    """Any rover with any drone."""

    one_at_a_time_swaps = True

    def _all_combos(self) -> list[tuple[str, str]]:
        return [(g, a) for g in self.fleet.ugv_ids for a in self.fleet.uav_ids]

    def idle_drone(self, drone: VehiclePlan) -> Dispatch | None:
        return take_over(self, drone)


ALLOCATIONS = {"pairs": Pairs, "sections": Sections, "free": Free}
"""``swarm.mode`` -> its allocation."""
