"""The take-over rule (free swarm): an idle drone takes a task off a busy one.

It decides whether an idle drone takes over the task a rover is on while that task's drone
is still busy with another, and which task: the one where the delay to the task is less
than the flight time it saves the busy drone, by the widest margin.

Only when drones are clearly the bottleneck (rovers have waited more than twice as long for
drones as drones for rovers, in the estimates so far): the greedy allocation gives each
beam to the drone that finishes it first, which can keep a near, busy drone busier while
another stands idle. Otherwise rovers are the bottleneck, and a delay to their task costs
more than the drone time saved. The task keeps its id and names its new drone.
"""

from __future__ import annotations

from dataclasses import replace

from swarm.mission.events import Dispatch
from swarm.mission.fleet import VehiclePlan, point_key


def take_over(allocation, idle: VehiclePlan) -> Dispatch | None:
    """The task drone ``idle`` takes over now, if any (``allocation``: the free swarm's
    :class:`swarm.mission.allocation.Allocation`, for its fleet and estimates)."""
    f, travel, dwell_s = allocation.fleet, allocation.travel, allocation.dwell_s
    if 2 * f.drone_waits_s > f.rover_waits_s:
        return None
    best, best_gain = None, 0.0
    for ugv_id in f.ugv_ids:
        task_id = f.vehicles[ugv_id].active
        if task_id is None:
            continue
        t = f.tasks[task_id]
        busy = f.vehicles[t.task.uav_id]
        if busy is idle or busy.active == task_id or not busy.queue or busy.queue[0] != task_id or t.swap \
                or f.claims[point_key(t.task.uav_goal_m, 1)][1] > 1:
            continue  # its drone is on it already, it waits for a swap, or another task shares its point
        current = f.tasks[busy.active] if busy.active is not None else None
        busy_from = current.task.uav_goal_m if current is not None else busy.pos_m
        busy_start = max(f.now_s, current.est.done_s if current is not None else f.now_s)
        busy_leg_s = travel.uav_s(busy_from, t.task.uav_goal_m)
        old = max(t.est.ugv_s, busy_start + busy_leg_s) + dwell_s
        est = allocation.estimate(f.vehicles[ugv_id], idle, t.beam)
        if est.swap:
            continue
        new = max(t.est.ugv_s, est.uav_s) + dwell_s
        gain = (busy_leg_s + dwell_s) - max(0.0, new - old)
        if gain > best_gain:
            best, best_gain = (t, busy, est, new), gain
    if best is None:
        return None
    t, busy, est, new = best
    return Dispatch(idle.id, f.hand_over(t, busy, idle, replace(est, done_s=new)))
