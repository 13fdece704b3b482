"""The battery and swap policy: what a task costs a drone's battery, and when it swaps.

It decides:

* what flying a beam leaves of a drone's flight time, hovering included, and whether the
  drone must first fly home and swap (then the beam is estimated after that trip, as the
  drone will fly it): :meth:`BatteryPolicy.estimate`;
* how a reading's reported battery corrects the plan, and when a drone has swapped by its
  own rule (its reading is more than half a battery above the estimate): :meth:`sync`;
* when an idle drone is sent for a swap (:meth:`swap_now`): when it probably cannot afford
  its next task, and, where the allocation asks for it (a free swarm), one drone at a
  time ahead of need, so that the others cover for it. Drones that all start full would
  otherwise all swap at once, and every rover would wait.

Without a flight-time budget (``uav.flight_time_s: null``) :class:`NoBattery` plans drones
that fly for ever and never swap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.mission.events import Dispatch, SwapTask
from swarm.mission.fleet import Estimate, Fleet, PlannedTask, VehiclePlan
from swarm.plan.strategies import Travel


@dataclass(frozen=True)
class BatteryBudget:
    """A drone's flight-time budget as the allocator plans with it (docs/method.md §7: 18 min).

    A task is planned after a swap when it would leave less than ``reserve_s`` for the way
    home; the mission core then orders that swap before the task. The drones keep the same
    rule as a safety net. ``lift_s`` is one take-off or landing at home; ``margin_s`` what
    the thesis-model estimates leave out of the legs there and home (acceleration, yaw),
    so that the core's swaps come before the drones' own. All in seconds.
    """

    flight_time_s: float
    reserve_s: float
    swap_s: float
    lift_s: float
    margin_s: float = 0.0


class BatteryPolicy:
    """Drones with a flight-time budget.

    Parameters
    ----------
    budget : BatteryBudget
    fleet : Fleet
    travel : Travel
        Thesis-model travel times.
    dwell_s : float
        Time per reading.
    """

    def __init__(self, budget: BatteryBudget | None, fleet: Fleet, travel: Travel, dwell_s: float):
        self.budget, self.fleet, self.travel, self.dwell_s = budget, fleet, travel, dwell_s

    @property
    def full_s(self) -> float:
        """A full battery's flight time, s."""
        return self.budget.flight_time_s

    def estimate(self, drone: VehiclePlan, start_s: float, ugv_s: float, goal_m) -> Estimate:
        """The drone flies to ``goal_m`` from the end of its queue (``start_s``), the rover
        arrives at ``ugv_s``: when the beam is done, and what it leaves of the battery."""
        budget, uav_s = self.budget, self.travel.uav_s
        home_s = uav_s(drone.home_m, goal_m)
        if drone.plan_airborne:
            battery_s = drone.plan_battery_s - (start_s - drone.plan_free_s)  # hovering until then
            t_a = start_s + uav_s(drone.plan_pos_m, goal_m)
        else:
            battery_s, t_a = drone.plan_battery_s, start_s + budget.lift_s + home_s
        done = max(ugv_s, t_a) + self.dwell_s
        left = battery_s - (done - start_s)
        if not drone.plan_airborne or left - home_s - budget.lift_s - budget.margin_s >= budget.reserve_s:
            return Estimate(done, ugv_s, t_a, left, False, drone.plan_battery_s - left)
        landed = start_s + uav_s(drone.plan_pos_m, drone.home_m) + budget.lift_s + budget.swap_s
        t_a = landed + budget.lift_s + home_s
        done = max(ugv_s, t_a) + self.dwell_s
        return Estimate(done, ugv_s, t_a, budget.flight_time_s - (done - landed), True, done - landed)

    def sync(self, drone: VehiclePlan, done: PlannedTask, battery_s: float) -> None:
        """Re-estimate the drone's battery after its queue from what its reading of ``done``
        reported, less the estimated airborne time of the tasks still queued; a swap
        estimated in its queue makes the rest independent of the battery now, unless the
        drone has swapped on its own meanwhile (more than half a battery above the
        estimate): then the swaps planned in its queue are dropped."""
        later = self.fleet.later(drone)
        budget = self.budget
        if battery_s - done.est.uav_battery_s > (budget.flight_time_s - budget.reserve_s) / 2:
            for t in later:
                t.swap = False
        if drone.swap is None and not any(t.swap for t in later):
            drone.plan_battery_s = battery_s - sum(t.est.air_s for t in later)
            drone.plan_airborne = True

    def place(self, drone: VehiclePlan, battery_s: float | None) -> None:
        """A drone reported with ``battery_s`` left before the start (None: full)."""
        if battery_s is not None:
            drone.plan_battery_s = float(battery_s)

    def left_s(self, drone: VehiclePlan) -> float:
        """A drone's estimated flight time left now, s (it hovers while it waits)."""
        idle_s = max(0.0, self.fleet.now_s - drone.plan_free_s) if drone.plan_airborne else 0.0
        return drone.plan_battery_s - idle_s

    def slack_s(self, drone: VehiclePlan) -> float:
        """Flight time a drone has after its queue beyond an average task, the way home and
        the reserve, s (negative: it should swap before its next task)."""
        f, budget = self.fleet, self.budget
        home_s = self.travel.uav_s(drone.home_m, drone.plan_pos_m)
        return self.left_s(drone) - f.air_s / f.air_n - home_s - budget.lift_s - budget.margin_s - budget.reserve_s

    def swap_now(self, drone: VehiclePlan, one_at_a_time: bool) -> bool:
        """Whether an idle drone should go for a battery swap now.

        Always when it probably cannot afford its next task (the mission's average airborne
        time per task from here, then the way home). With ``one_at_a_time`` (a free swarm)
        also when no drone is swapping, it is the one that must swap soonest, another must
        swap before this one's swap would be over, and drones have time to spare (in the
        estimates so far they waited longer for rovers than rovers for them). A fixed
        pair's rover waits for its drone's swap whenever it comes: no early swaps there.
        """
        f, budget = self.fleet, self.budget
        if not drone.plan_airborne or not f.air_n:
            return False
        slack = self.slack_s(drone)
        if slack < 0:
            return True
        if not one_at_a_time:
            return False
        if f.drone_waits_s <= f.rover_waits_s:
            return False  # drones are the bottleneck: an early swap costs more than it saves
        drones = [f.vehicles[a] for a in f.uav_ids if a not in f.lost and a != drone.id]
        if any(o.swap is not None for o in drones):
            return False
        swap_s = 2 * (self.travel.uav_s(drone.home_m, drone.pos_m) + budget.lift_s) + budget.swap_s  # there and back
        # when each other drone will have to swap, from now
        others = [self.slack_s(o) + max(0.0, o.plan_free_s - f.now_s) for o in drones if o.plan_airborne]
        if any(r < slack for r in others):
            return False  # another drone's turn comes first
        return any(r < slack + swap_s for r in others)

    def start_swap(self, drone: VehiclePlan, planned: bool = False) -> Dispatch:
        """Send a drone home for a swap: one its next task was planned after (``planned``:
        the queue's estimates include it), or an idle one, now rather than when its next
        task comes."""
        budget = self.budget
        task = SwapTask(self.fleet.new_task_id(), drone.id, tuple(map(float, drone.home_m)))
        drone.swap = task.task_id
        if not planned:
            self.on_pad(drone, self.fleet.now_s + self.travel.uav_s(drone.home_m, drone.pos_m)
                        + budget.lift_s + budget.swap_s)
        return Dispatch(drone.id, task)

    def on_pad(self, drone: VehiclePlan, free_s: float, battery_s: float | None = None) -> None:
        """Plan the drone as standing on its pad from ``free_s`` (mission clock) with
        ``battery_s`` of flight time (s; None: a full battery)."""
        drone.plan_pos_m, drone.plan_free_s, drone.plan_airborne = drone.home_m.copy(), free_s, False
        drone.plan_battery_s = self.full_s if battery_s is None else float(battery_s)


class NoBattery(BatteryPolicy):
    """Drones without a flight-time budget: they fly for ever and never swap."""

    full_s = np.inf

    def estimate(self, drone: VehiclePlan, start_s: float, ugv_s: float, goal_m) -> Estimate:
        t_a = start_s + self.travel.uav_s(drone.plan_pos_m, goal_m)
        return Estimate(max(ugv_s, t_a) + self.dwell_s, ugv_s, t_a, np.inf, False)

    def sync(self, drone, done, battery_s) -> None:
        pass

    def place(self, drone, battery_s) -> None:
        pass

    def swap_now(self, drone, one_at_a_time: bool) -> bool:
        return False


def battery_policy(budget: BatteryBudget | None, fleet: Fleet, travel: Travel, dwell_s: float) -> BatteryPolicy:
    """The policy for a budget (None: no budget)."""
    return (NoBattery if budget is None else BatteryPolicy)(budget, fleet, travel, dwell_s)
