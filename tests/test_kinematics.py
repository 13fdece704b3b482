import math

import numpy as np
import pytest

from sim.fastsim import FastSim
from sim.kinematics import Battery, Motion, trapezoid_s
from swarm.build import build
from swarm.config import load_mission_config
from swarm.plan.paths import GridGraph
from tests.conftest import THESIS


def test_trapezoid_profile():
    # long leg: cruise at v with a ramp of v/a at each end
    assert trapezoid_s(10.0, 2.0, 1.0) == pytest.approx(10 / 2 + 2 / 1)
    # short leg: triangle profile, never reaches v
    assert trapezoid_s(1.0, 2.0, 1.0) == pytest.approx(2 * math.sqrt(1.0))
    assert trapezoid_s(0.0, 2.0, 1.0) == 0.0


def test_thesis_model_is_path_length_over_speed(open_world):
    g = GridGraph(open_world.ugv_free, 1.0)
    m = Motion(open_world, g, "thesis", 0.5, 1.0, 90.0, ground=True)
    leg = m.leg([1.5, 1.5, 0.5], [4.5, 5.5, 0.5], 0.0)
    octile = 3 * math.sqrt(2) + 1  # 3 diagonal steps and 1 straight
    assert leg.distance_m == pytest.approx(octile)
    assert leg.duration_s == pytest.approx(octile / 0.5)


def test_rover_turns_on_the_spot_before_driving(open_world):
    g = GridGraph(open_world.ugv_free, 1.0)
    m = Motion(open_world, g, "kinematic", 1.0, 0.5, 90.0, ground=True)
    ahead = m.leg([1.5, 1.5, 0.5], [9.5, 1.5, 0.5], heading_rad=0.0)
    behind = m.leg([9.5, 1.5, 0.5], [1.5, 1.5, 0.5], heading_rad=0.0)
    assert ahead.distance_m == pytest.approx(8.0)
    assert ahead.duration_s == pytest.approx(trapezoid_s(8.0, 1.0, 0.5))
    assert behind.duration_s == pytest.approx(ahead.duration_s + 180 / 90)  # 180 deg turn first
    assert behind.heading_rad == pytest.approx(math.pi)


def test_drone_flies_smoothed_paths_and_yaws_to_face_the_rover(open_world):
    g = GridGraph(open_world.uav_free, 1.0)
    m = Motion(open_world, g, "kinematic", 2.0, 1.0, 30.0, ground=False)
    leg = m.leg([1.5, 1.5, 9.5], [13.5, 10.5, 9.5], 0.0, face_m=[13.5, 20.0, 0.5])
    # smoothed: one straight segment, not the octile grid path
    assert leg.distance_m == pytest.approx(15.0)
    assert leg.heading_rad == pytest.approx(math.pi / 2)
    assert leg.duration_s == pytest.approx(max(trapezoid_s(15.0, 2.0, 1.0), 90 / 30))
    slow_yaw = Motion(open_world, g, "kinematic", 2.0, 1.0, 1.0, ground=False)
    assert slow_yaw.leg([1.5, 1.5, 9.5], [13.5, 10.5, 9.5], 0.0, face_m=[13.5, 20.0, 0.5]).duration_s \
        == pytest.approx(90.0)


def test_battery_reserve():
    b = Battery(100.0, 20.0, 30.0)
    assert b.affords(80.0) and not b.affords(80.1)
    b.drain(70.0)
    assert b.remaining_s == pytest.approx(30.0)
    b.swap()
    assert b.remaining_s == 100.0 and b.swaps == 1
    assert Battery(None, 20, 30).affords(1e12)


def _sim(*overrides):
    cfg = load_mission_config(None, [*THESIS, "scenario.map=M0-0", *overrides])
    sim = FastSim(build(cfg))
    return sim.run(), sim


def test_kinematic_model_is_slower_than_the_thesis_estimate():
    thesis, _ = _sim("beams=90", "time.model=thesis", "uav.flight_time_s=null")
    kin, _ = _sim("beams=90", "time.model=kinematic", "time.dwell_s=0", "time.arrival_m=0",
                  "uav.flight_time_s=null")
    assert kin["mission_time_s"] > 1.2 * thesis["mission_time_s"]
    # same decisions, same beams: only the clock differs
    assert kin["plume_error"] == pytest.approx(thesis["plume_error"])


def test_battery_swaps_enter_the_mission_clock():
    rows = []
    no_swap, _ = _sim("beams=120", "uav.flight_time_s=null")
    cfg = load_mission_config(None, [*THESIS, "beams=120", "uav.flight_time_s=300", "uav.reserve_s=60",
                                 "uav.swap_s=200"])
    sim = FastSim(build(cfg), on_beam=rows.append)
    swapped = sim.run()
    assert swapped["battery_swaps"] >= 2
    # each swap costs at least the swap time on the mission clock
    assert swapped["mission_time_s"] >= no_swap["mission_time_s"] + swapped["battery_swaps"] * 200
    # the drone never ran below the reserve: at most 300 - 60 s airborne between swaps
    assert sim.uavs["uav0"].battery.used_s <= 300 - 60 + 1e-6


def test_dwell_time_is_added_per_beam():
    a, _ = _sim("beams=30", "time.dwell_s=0", "time.arrival_m=0", "uav.flight_time_s=null")
    b, _ = _sim("beams=30", "time.dwell_s=2", "time.arrival_m=0", "uav.flight_time_s=null")
    assert b["mission_time_s"] == pytest.approx(a["mission_time_s"] + 30 * 2, rel=1e-9)


def test_trajectory_poses_follow_the_profile(open_world):
    g = GridGraph(open_world.ugv_free, 1.0)
    m = Motion(open_world, g, "kinematic", 1.0, 0.5, 90.0, ground=True)
    traj = m.leg([1.5, 1.5, 0.5], [9.5, 1.5, 0.5], heading_rad=math.pi / 2)
    turn = 1.0  # 90 deg at 90 deg/s, on the spot
    np.testing.assert_allclose(traj.at(turn)[0], [1.5, 1.5, 0.5])
    assert traj.at(turn / 2)[1] == pytest.approx(math.pi / 4)
    # accelerating at 0.5 m/s^2: 0.25 m after 1 s of driving
    np.testing.assert_allclose(traj.at(turn + 1.0)[0], [1.75, 1.5, 0.5])
    np.testing.assert_allclose(traj.at(traj.duration_s + 5)[0], [9.5, 1.5, 0.5])
    # within 1 m of the goal: decelerating from 1 m/s over the last 1 m takes 2 s
    assert traj.arrival_s(1.0) == pytest.approx(traj.duration_s - 2.0, abs=0.011)


def test_vehicles_measure_from_where_they_actually_are():
    rows = []
    cfg = load_mission_config(None, [*THESIS, "beams=20", "time.arrival_m=1.0"])
    FastSim(build(cfg), on_beam=rows.append).run()
    # arrival within 1 m, then a 1 s dwell: close to but not exactly at the voxel centres
    off = [abs(r["uav_x"] - (math.floor(r["uav_x"]) + 0.5)) + abs(r["uav_y"] - (math.floor(r["uav_y"]) + 0.5))
           for r in rows]
    assert max(off) > 1e-3
    for r in rows:
        for k in ("ugv", "uav"):
            p = np.array([r[f"{k}_x"], r[f"{k}_y"], r[f"{k}_z"]])
            assert np.linalg.norm(p - (np.floor(p) + 0.5)) <= 1.0 + 1e-9


@pytest.mark.parametrize("length,speed,accel", [(10.0, 2.0, 1.0), (1.5, 2.0, 1.0), (3.0, 1.0, None), (0.8, 1.0, 0.5)])
def test_arrival_time_is_exact(length, speed, accel):
    from sim.kinematics import Trajectory

    traj = Trajectory([0.0, 0.0, 0.0], 0.0, speed, accel)
    traj.move([length, 0.0, 0.0])
    t = traj.arrival_s(1.0)
    if length <= 1.0:
        assert t == 0.0
    else:
        assert traj.positions([t])[0][0] == pytest.approx(length - 1.0, abs=1e-9)
        assert traj.positions([t - 0.01])[0][0] < length - 1.0
