"""The mission core driven by the fast simulator: strategies, pairs, determinism."""

import numpy as np
import pytest

from sim.fastsim import FastSim
from swarm.beams import beam_rows
from swarm.build import build, load_truth
from swarm.config import load_mission_config
from swarm.estimate import plume_error
from swarm.plan.cost import CostWeights
from swarm.plan.strategies import PlanState
from tests.conftest import THESIS


def run(*overrides):
    rows = []
    sim = FastSim(build(load_mission_config(None, [*THESIS, *overrides])), on_beam=rows.append)
    return sim.run(), rows, sim


def test_pattern_batches_are_measured_then_reconstructed():
    summary, rows, sim = run("beams=27", "strategy.patterns=[hourglass_9_4_4]")
    errs = [r["plume_error"] for r in rows]
    # the estimate (and so the error) changes only with the 9th beam of a pattern, when the
    # next one is planned from it; and it does change, for the better
    changes = [i for i in range(1, len(errs)) if errs[i] != errs[i - 1]]
    assert changes and all(i % 9 == 8 for i in changes)
    assert errs[-1] < errs[0]
    assert summary["beams"] == 27 and summary["plume_error"] == pytest.approx(errs[-1], abs=1e-6)


def test_measurements_shape_the_plan_toward_the_plume():
    summary, rows, sim = run("beams=400", "strategy.kind=best_beam", "cost.c=30")
    assert summary["plume_error"] < 0.95
    values = np.array([r["value"] for r in rows])
    # once gas has been seen, most beams go through it
    assert (values[200:] > 0).mean() > 0.5


def test_random_reference_improves_with_beams():
    summary, rows, _ = run("beams=300", "strategy.kind=random")
    assert rows[-1]["plume_error"] < rows[30]["plume_error"] < 1.0


def test_two_pairs_share_one_reconstruction():
    summary, rows, sim = run("beams=60", "swarm.ugvs=2", "swarm.uavs=2", "strategy.patterns=[cross_9_2_2]")
    assert summary["beams"] == 60
    assert {r["ugv_id"] for r in rows} == {"ugv0", "ugv1"}
    assert {r["uav_id"] for r in rows} == {"uav0", "uav1"}
    # one shared estimate: its error matches the rows' final figure
    assert plume_error(sim.mission.estimate, sim.truth) == pytest.approx(summary["plume_error"])
    times = [r["time_s"] for r in rows]
    assert times == sorted(times)


def test_more_pairs_than_start_positions_is_a_clear_error():
    from swarm.errors import InputError

    with pytest.raises(InputError, match="500 rovers and 500 drones need 500 start cells"):
        build(load_mission_config(None, [*THESIS, "swarm.ugvs=500", "swarm.uavs=500"]))


def test_no_default_start_lies_in_a_pocket_walled_in_by_obstacles(tmp_path):
    """A ring of boxes around the first default start cell (1, 1) (held-out map H09 had
    one: its rover never left that cell, and every method mapped nothing): the rovers start
    in the open, where they can drive over the whole rest of the ground."""
    from PIL import Image

    from sim.scenarios import map_heights
    from swarm.world import MAP_PIXEL_M, image_from_heights

    h = map_heights("M0-0")
    px = int(round(1 / MAP_PIXEL_M))
    h[0:3 * px, 0:3 * px] = 3.0
    h[px:2 * px, px:2 * px] = 0.0          # cell (1, 1) free, its eight neighbours boxes
    path = tmp_path / "pocket.png"
    Image.fromarray(image_from_heights(h), mode="L").save(path)
    setup = build(load_mission_config(None, [*THESIS, f"scenario.map={path}", "swarm.ugvs=2", "swarm.uavs=2"]))
    pocket = setup.world.voxel_of([1.5, 1.5, 0.0])
    assert not any(np.allclose(p[:2], (1.5, 1.5)) for p in setup.ugvs.values())
    assert not setup.world.ugv_free[pocket[1], pocket[0]]      # unreachable, so not ground to plan on
    # M0-0's 18 x 18 ground inside its border, less the block's three boxed cells and the pocket
    assert setup.world.ugv_free.sum() == 18 * 18 - 3 - 1 and setup.warnings == ()
    alone = build(load_mission_config(None, [f"scenario.map={path}", "swarm.ugv_starts_m=[[1.5, 1.5]]"]))
    assert alone.warnings == ("swarm.ugv_starts_m: the rovers start at (1.5, 1.5) in a region of 1 free ground "
                              "cells; the map's largest has 320: the rovers can read only from their own",)
    from swarm.errors import InputError

    with pytest.raises(InputError, match=r"rover 1's start \(10.5, 10.5\) cannot be reached from rover 0's "
                                         r"\(1.5, 1.5\) over free ground"):
        build(load_mission_config(None, [*THESIS, f"scenario.map={path}", "swarm.ugvs=2", "swarm.uavs=2",
                                         "swarm.ugv_starts_m=[[1.5, 1.5], [10.5, 10.5]]"]))


def test_default_starts_spread_a_fleet_over_the_area():
    """The first rover starts in the south-west corner, as a single pair always did; each
    further default start is the lattice cell farthest from those chosen: four rovers take
    the four corners, and a given start pushes the defaults away from it."""
    corners = {(1.5, 1.5), (17.5, 17.5), (17.5, 1.5), (1.5, 17.5)}
    four = build(load_mission_config(None, [*THESIS, "swarm.ugvs=4", "swarm.uavs=4"]), planners=False)
    starts = [tuple(float(c) for c in p[:2]) for p in four.ugvs.values()]
    assert starts[0] == (1.5, 1.5) and set(starts) == corners
    assert [tuple(float(c) for c in p[:2]) for p in four.uavs.values()] == starts   # each drone above its rover
    free = build(load_mission_config(None, [*THESIS, "swarm.mode=free", "swarm.ugvs=1", "swarm.uavs=2",
                                            "swarm.ugv_starts_m=[[1.5, 1.5]]"]), planners=False)
    assert tuple(float(c) for c in free.uavs["uav1"][:2]) == (17.5, 17.5)


@pytest.mark.parametrize("strategy", ["random", "best_beam", "n_best", "pattern"])
def test_every_strategy_is_deterministic(strategy):
    a = run("beams=20", f"strategy.kind={strategy}")[1]
    b = run("beams=20", f"strategy.kind={strategy}")[1]
    assert len(a) == 20 and a == b


def test_the_exact_sensor_integrates_exact_chords_and_adds_its_noise():
    exact = ("beams=30", "reconstruction.traversal=exact", "sensor.model=exact")
    _, clean, sim = run(*exact)
    summary, noisy, _ = run(*exact, "sensor.noise_std=0.01")
    assert summary["beams"] == len(noisy) == 30
    world, truth = sim.setup.world, sim.truth

    def integral(r, traversal):  # ppm·m: the plume's column and the background's
        ends = [np.array([[r[f"{k}_x"], r[f"{k}_y"], r[f"{k}_z"]]]) for k in ("ugv", "uav")]
        rows = beam_rows(world, *ends, traversal)
        return float((rows.rows @ truth)[0] + sim.cfg.sensor.background_ppm * rows.length_m[0])
    assert max(abs(r["value"] - integral(r, "exact")) for r in clean) < 1e-5
    assert max(abs(r["value"] - integral(r, "bresenham")) for r in clean) > 0.1  # not the matched model
    # the first pattern is planned before any reading: same beams, readings apart by the noise
    first = range(9)
    assert all(noisy[i]["ugv_x"] == clean[i]["ugv_x"] and noisy[i]["uav_y"] == clean[i]["uav_y"] for i in first)
    diff = np.array([noisy[i]["value"] - clean[i]["value"] for i in first])
    assert 0.005 < diff.std() < 0.02


def test_variance_term_steers_the_planner():
    setup = build(load_mission_config(None, [*THESIS, "strategy.patterns=[cross_9_2_2]"]))
    world, planner = setup.world, setup.planners[None]
    n = world.n_state
    centre = np.array([10.5, 10.5, 0.5])
    # high variance (= cheap under eq. 3.5) only in the north-east corner columns
    ijk = np.stack(np.unravel_index(world.voxel_of_state, world.shape), axis=1)  # (iz, iy, ix)
    variance = np.where((ijk[:, 2] >= 14) & (ijk[:, 1] >= 14), 100.0, 0.0)
    state = PlanState(np.zeros(n), np.zeros(n), centre, centre + [0, 0, 9], variance)
    rng = np.random.default_rng(0)
    plain = planner.plan(state, rng, 100)
    planner.weights = CostWeights(c=3000, d=0.2, m=2, v=1e5)
    steered = planner.plan(state, rng, 100)
    assert np.mean([b.ugv_m[:2] for b in plain], axis=0) == pytest.approx([10.5, 10.5], abs=1.01)
    assert (np.mean([b.ugv_m[:2] for b in steered], axis=0) > 14).all()


@pytest.mark.parametrize("v", [0, 10])
def test_mission_hands_the_variance_to_the_planner_only_when_v_is_set(v):
    sim = FastSim(build(load_mission_config(None, [*THESIS, "beams=10", "strategy.patterns=[cross_9_2_2]", f"cost.v={v}"])))
    planner, seen = sim.setup.planners[None], []
    plan = planner.plan

    def spy(state, rng, limit):
        seen.append(state.variance)
        return plan(state, rng, limit)
    planner.plan = spy
    assert sim.run()["beams"] == 10 and len(seen) >= 2
    if v == 0:
        assert all(var is None for var in seen)
    else:
        n = sim.setup.world.n_state
        assert all(var is not None and var.shape == (n,) and (var > 0).all() for var in seen)
        assert not np.array_equal(seen[0], seen[-1])  # the beams measured since narrowed it


def test_obstacle_maps_only_measure_valid_beams():
    summary, rows, sim = run("beams=100", "scenario.map=M2-2", "strategy.kind=random")
    assert summary["beams"] == 100 and len(rows) == 100
    world = sim.setup.world
    assert world.occupied.any()
    for r in rows:  # every recorded beam has line of sight between the poses it was measured at
        ends = [np.array([[r[f"{k}_x"], r[f"{k}_y"], r[f"{k}_z"]]]) for k in ("ugv", "uav")]
        b = beam_rows(world, *ends)
        assert b.valid[0] and int(b.n_voxels[0]) == r["n_voxels"] > 0


def test_a_set_of_patterns_is_chosen_among():
    setup = build(load_mission_config(None, [*THESIS, "strategy.patterns=[hourglass_9_4_4,cross_9_2_2]"]))
    planner = setup.planners[None]
    c = planner.candidates
    assert set(c.labels) == {"hourglass_9_4_4", "cross_9_2_2"}
    n = setup.world.n_state
    rng = np.random.default_rng(0)
    for kind in ("hourglass_9_4_4", "cross_9_2_2"):
        g = c.labels.index(kind) + 7  # some placement of this kind
        while c.labels[g] != kind:
            g += 1
        cols = np.unique(np.concatenate([b.cols for b in c.beams(g)]))
        crossings = np.full(n, 1e6)
        crossings[cols] = 0.0  # only this placement's voxels are unexplored
        state = PlanState(np.zeros(n), crossings, np.array([10.5, 10.5, 0.5]), np.array([10.5, 10.5, 9.5]))
        chosen = planner.plan(state, rng, 100)
        assert {b.pattern for b in chosen} == {kind}
        assert np.array_equal(np.unique(np.concatenate([b.cols for b in chosen])), cols)


def test_world_size_and_voxel_edge_are_configurable():
    setup = build(load_mission_config(None, [*THESIS, "world.voxel_m=0.5", "strategy.patterns=[cross_18_4_4]"]))
    assert setup.world.shape == (20, 40, 40)
    # the 1 m plume sampled at 0.5 m: 8 times the voxels, same sphere
    assert (load_truth(setup) > 0).sum() == pytest.approx(8 * 280, rel=0.01)
    summary, rows, _ = run("beams=20", "world.voxel_m=0.5", "strategy.patterns=[cross_18_4_4]")
    assert summary["beams"] == 20


def test_sections_keep_each_pair_in_its_own_section():
    setup = build(load_mission_config(None, [*THESIS, "beams=120", "swarm.mode=sections", "swarm.ugvs=4", "swarm.uavs=4",
                                         "strategy.patterns=[hourglass_9_2_2]"]))
    rows = []
    FastSim(setup, on_beam=rows.append).run()
    assert {r["ugv_id"] for r in rows} == {"ugv0", "ugv1", "ugv2", "ugv3"}
    for r in rows:
        mask = setup.sections[r["ugv_id"]]
        for k in ("ugv", "uav"):
            ix, iy = int(r[f"{k}_x"] // 1), int(r[f"{k}_y"] // 1)
            # measured within 1 m of a goal inside the section
            near = mask[max(iy - 1, 0):iy + 2, max(ix - 1, 0):ix + 2]
            assert near.any()
        assert r["uav_id"] == r["ugv_id"].replace("ugv", "uav")


def test_two_drones_are_never_sent_to_the_same_point_at_once():
    setup = build(load_mission_config(None, [*THESIS, "beams=200", "swarm.mode=free", "swarm.ugvs=2", "swarm.uavs=3",
                                         "strategy.patterns=[pyramid_9_3_3]"]))
    sim = FastSim(setup)
    mission = sim.mission
    seen = []
    orig = mission.allocation.assign

    def check(beam, planning_ugv, planned_uav=None):
        orig(beam, planning_ugv, planned_uav)
        goals = {}
        for t in mission.fleet.tasks.values():
            key = tuple(np.round(t.task.uav_goal_m, 3))
            goals.setdefault(key, set()).add(t.task.uav_id)
        seen.append(max(len(v) for v in goals.values()))
    mission.allocation.assign = check
    sim.run()
    assert seen and max(seen) == 1


def _drive(mission, dispatches, lose=None, back=None, battery=None):
    """Measure every task whose two vehicles are both on it; ``lose``/``back``: {beam: vid};
    ``battery(task)``: the drone's flight time left that the reading reports (s). Battery
    swaps ordered are done 10 s later."""
    from swarm.mission import Reading

    seen = list(dispatches)
    swaps = [d for d in seen if d.is_swap]
    t = 0.0
    while not mission.done:
        t += 10.0
        for d in swaps:
            seen += mission.on_swapped(d.task.task_id, t)
        swaps = []
        ready = [v.active for v in mission.fleet.vehicles.values() if v.active is not None and
                 mission.fleet.vehicles[mission.task(v.active).ugv_id].active == v.active and
                 mission.fleet.vehicles[mission.task(v.active).uav_id].active == v.active]
        assert ready, "deadlock: no task has both its vehicles"
        task = mission.task(ready[0])
        left = battery(task) if battery else None
        _, new = mission.on_measurement(Reading(task.task_id, task.ugv_goal_m, task.uav_goal_m, 1.0, t, left))
        if lose and mission.measured in lose:
            void, more = mission.vehicle_lost(lose.pop(mission.measured), t)
            new += more
        if back and mission.measured in back:
            vid = back.pop(mission.measured)
            new += mission.vehicle_back(vid, mission.fleet.vehicles[vid].pos_m, t)
        seen += new
        swaps += [d for d in new if d.is_swap]
    return seen


def _battery_mission(mode, ugvs, uavs, beams=30):
    from swarm.build import make_mission

    setup = build(load_mission_config(None, [*THESIS, f"beams={beams}", f"swarm.ugvs={ugvs}", f"swarm.uavs={uavs}",
                                         f"swarm.mode={mode}", "strategy.kind=random",
                                         "uav.flight_time_s=600", "uav.reserve_s=60", "uav.swap_s=100"]))
    return make_mission(setup, np.random.default_rng(0))


def test_a_task_the_battery_cannot_afford_is_planned_after_a_swap_that_is_ordered_first():
    from swarm.mission import Reading

    mission = _battery_mission("pairs", 1, 1)
    first = mission.start()[0].task
    # the reading reports the drone just above its reserve: its next task needs a swap first
    _, new = mission.on_measurement(Reading(first.task_id, first.ugv_goal_m, first.uav_goal_m, 1.0, 10.0, 65.0))
    swap = next(d for d in new if d.vehicle_id == "uav0")
    assert swap.is_swap and swap.goal_m == tuple(mission.fleet.vehicles["uav0"].home_m)
    drone = mission.fleet.vehicles["uav0"]
    planned = mission.fleet.tasks[drone.queue[0]]
    assert planned.est.uav_battery_s > 400  # from a fresh battery, less that task
    assert drone.plan_free_s > 10.0 + mission.battery.budget.swap_s  # the swap is on the estimated clock
    after = mission.on_swapped(swap.task.task_id, 150.0)
    assert [d.task.task_id for d in after if d.vehicle_id == "uav0"] == [planned.task.task_id]


def test_a_restarted_core_plans_from_where_the_vehicles_are_and_their_batteries():
    fresh = _battery_mission("pairs", 1, 1)
    assert not [d for d in fresh.start() if d.is_swap]  # from its start: a full battery
    mission = _battery_mission("pairs", 1, 1)
    drone, rover = mission.fleet.vehicles["uav0"], mission.fleet.vehicles["ugv0"]
    placed = rover.home_m + [2.0, 0.0, 0.0]
    mission.place("ugv0", placed)
    mission.place("uav0", drone.home_m, battery_s=65.0)  # in the air, just above its reserve
    first = mission.start()
    assert [d.vehicle_id for d in first if d.is_swap] == ["uav0"]  # home first
    task = mission.fleet.tasks[next(d.task.task_id for d in first if d.vehicle_id == "ugv0")]
    assert task.est.ugv_s == pytest.approx(mission.allocation.travel.ugv_s(placed, task.beam.ugv_m))  # from there
    with pytest.raises(ValueError, match="only before start"):
        mission.place("ugv0", rover.home_m)
    landed = _battery_mission("pairs", 1, 1)
    landed.place("uav0", np.r_[landed.fleet.vehicles["uav0"].home_m[:2], 0.0], battery_s=65.0)
    assert not landed.fleet.vehicles["uav0"].plan_airborne  # on its pad


def test_an_idle_drone_low_on_battery_is_sent_for_a_swap_and_works_again_after_it():
    mission = _battery_mission("free", 1, 2)
    # every reading reports uav1 just above its reserve, uav0 with plenty left
    seen = _drive(mission, mission.start(), battery=lambda t: 65.0 if t.uav_id == "uav1" else 500.0)
    swaps = [d for d in seen if d.is_swap]
    assert mission.measured == 30 and swaps and swaps[0].vehicle_id == "uav1"
    assert swaps[0].goal_m == tuple(mission.fleet.vehicles["uav1"].home_m)
    first_swap = seen.index(swaps[0])
    assert any(not d.is_swap and d.task.uav_id == "uav1" for d in seen[first_swap:])  # back at work


def test_free_swarm_drones_swap_one_at_a_time():
    mission = _battery_mission("free", 1, 3)
    mission.start()
    drones = [v for v in mission.fleet.vehicles.values() if not v.ground]
    idle = [v for v in drones if v.active is None and not v.queue]
    assert len(idle) == 2
    # the idle drones are low enough that their swaps would overlap, none is at its
    # reserve; the busy one has more left
    for v in drones:
        v.plan_airborne = True
        v.plan_battery_s = 500.0 if v not in idle else 300.0 + 10 * idle.index(v)
    mission.fleet.air_s, mission.fleet.air_n = 50.0, 1
    swaps = [d for d in mission._dispatch_idle() if d.is_swap]
    assert [d.vehicle_id for d in swaps] == [idle[0].id]  # one, the lowest
    assert not [d for d in mission._dispatch_idle() if d.is_swap]  # the other waits for it
    after = mission.on_swapped(swaps[0].task.task_id, 200.0)
    assert mission.fleet.vehicles[idle[0].id].plan_battery_s == mission.battery.full_s
    assert [d.vehicle_id for d in after if d.is_swap] == [idle[1].id]  # now its turn


def test_fixed_pairs_do_not_swap_early():
    mission = _battery_mission("pairs", 2, 2)
    mission.start()
    for v in mission.fleet.vehicles.values():
        if not v.ground:
            v.plan_airborne, v.plan_battery_s = True, 300.0
    mission.fleet.air_s, mission.fleet.air_n = 50.0, 1
    assert not [d for d in mission._dispatch_idle() if d.is_swap]


@pytest.mark.parametrize("mode", ["pairs", "free"])
def test_a_lost_drone_gets_no_more_work_and_its_tasks_go_to_the_others(mode):
    from swarm.build import make_mission

    setup = build(load_mission_config(None, [*THESIS, "beams=60", "swarm.ugvs=2", "swarm.uavs=2", f"swarm.mode={mode}",
                                         "strategy.kind=random"]))
    mission = make_mission(setup, np.random.default_rng(0))
    mission.start()
    queued = len(mission.fleet.vehicles["uav1"].queue) + (mission.fleet.vehicles["uav1"].active is not None)
    void, new = mission.vehicle_lost("uav1", 0.0)
    assert len(void) == queued > 0 and mission.reassigned > 0
    assert mission.vehicle_lost("uav1", 0.0) == ([], [])  # idempotent
    assert all(t not in mission.fleet.tasks for t in void)
    after = _drive(mission, new)
    assert mission.measured == 60
    assert all(d.task.uav_id == "uav0" for d in after)
    if mode == "free":  # both rovers keep working with the remaining drone
        assert {d.task.ugv_id for d in after} == {"ugv0", "ugv1"}


def test_a_vehicle_that_is_back_gets_work_again():
    from swarm.build import make_mission

    setup = build(load_mission_config(None, [*THESIS, "beams=80", "swarm.ugvs=2", "swarm.uavs=2", "swarm.mode=free",
                                         "strategy.kind=random"]))
    mission = make_mission(setup, np.random.default_rng(0))
    seen = _drive(mission, mission.start(), lose={10: "uav0"}, back={30: "uav0"})
    assert mission.measured == 80 and not mission.lost
    late = [d for d in seen if d.task.task_id > max(d.task.task_id for d in seen) - 20]
    assert any(d.task.uav_id == "uav0" for d in late)


def test_losing_every_drone_stalls_the_mission_instead_of_spinning():
    from swarm.build import make_mission

    setup = build(load_mission_config(None, [*THESIS, "beams=20", "strategy.kind=random"]))
    mission = make_mission(setup, np.random.default_rng(0))
    mission.start()
    void, new = mission.vehicle_lost("uav0", 0.0)
    assert new == [] and mission.stalled and not mission.done
    assert mission.vehicle_back("uav0", setup.uavs["uav0"], 1.0) and not mission.stalled


def test_an_idle_drone_takes_over_a_waiting_rovers_task_when_drones_are_the_bottleneck():
    # best beams near the vehicles: short rover moves, the drones fly: drones are the bottleneck
    setup = build(load_mission_config(None, [*THESIS, "beams=300", "swarm.ugvs=2", "swarm.uavs=2", "swarm.mode=free",
                                         "strategy.kind=best_beam", "cost.c=30"]))
    sim = FastSim(setup)
    taken = []
    take_over = sim.mission.allocation.idle_drone

    def spy(a):
        d = take_over(a)
        if d is not None:
            taken.append((a.id, d.task))
        return d
    sim.mission.allocation.idle_drone = spy
    summary = sim.run()
    assert summary["beams"] == 300 and taken
    assert sim.mission.fleet.rover_waits_s > 2 * sim.mission.fleet.drone_waits_s
    for drone, task in taken:  # the task names its new drone, and it was measured
        assert task.uav_id == drone and task.task_id not in sim.mission.fleet.tasks


def test_no_take_over_when_rovers_are_the_bottleneck():
    setup = build(load_mission_config(None, [*THESIS, "beams=150", "swarm.ugvs=2", "swarm.uavs=2", "swarm.mode=free",
                                         "strategy.kind=random"]))
    sim = FastSim(setup)
    sim.mission.allocation.idle_drone = lambda a, f=sim.mission.allocation.idle_drone: \
        pytest.fail("took over") if f(a) else None
    sim.run()
    assert sim.mission.fleet.drone_waits_s * 2 > sim.mission.fleet.rover_waits_s


def test_the_drones_battery_estimate_follows_its_readings_through_long_queues():
    # hourglass batches queue 9 tasks at a time; each reading corrects the estimate once
    sim = FastSim(build(load_mission_config(None, [*THESIS, "beams=60", "strategy.patterns=[hourglass_9_4_4]"])))
    summary = sim.run()
    assert summary["battery_swaps"] == 0  # about 350 s of a 1080 s battery: no swap needed
    drone, battery = sim.mission.fleet.vehicles["uav0"], sim.uavs["uav0"].battery
    assert abs(drone.plan_battery_s - battery.remaining_s) < 30.0
