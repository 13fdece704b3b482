"""A mission over impaired links (bench/links.py at a small scale): every agent's Zenoh link
to the router through its own Toxiproxy proxy, 100 +/- 50 ms each way on every link, and the
drone's link black-holed for 3 s (twice the lease) mid-mission. The full cases and their
figures: ``make links``, docs/reliability.md."""

import pytest

from bench.links import LATENCY, Fault, Toxic, run_case
from bench.toxiproxy import ToxiproxyMissing, find_binary
from swarm.bus import LEASE_MS


@pytest.fixture(scope="module")
def toxiproxy():
    try:
        return find_binary()
    except ToxiproxyMissing as exc:
        pytest.fail(str(exc), pytrace=False)


@pytest.mark.wall_clock(nice=5)
@pytest.mark.xdist_group("agent-processes")  # one burst of agent start-ups at a time
def test_a_mission_over_lagging_links_rides_out_a_drone_black_hole_and_never_flies_a_voided_goal(toxiproxy, tmp_path):
    blackhole = Fault(Toxic("uav0", "timeout", {"timeout": 0}), 3.0)
    r = run_case("latency-blackhole", tmp_path / "run", beams=16, speedup=20, fault_after=4, mission="pair",
                 toxics=(LATENCY,), faults=(blackhole,))
    assert r["completed"] and r["faults_applied"] and r["restarts"] == {}
    assert r["readings_equal_beams"] and r["beams_in_estimate"] == 16
    t = r["timings"]["timeout uav0"]
    # seen by the allocator and by the drone itself within the lease and a round trip or two
    assert t["detect_s"] is not None and t["detect_s"] <= LEASE_MS / 1000 + 1.0, t
    assert t["vehicle_detect_s"] is not None and t["vehicle_detect_s"] <= LEASE_MS / 1000 + 1.0, t
    # back in the plan and at work after the restore (Zenoh's reconnection period)
    assert t["recover_s"] is not None and t["working_s"] is not None, t
    # the drone held when cut off, and flew no goal the allocator had voided
    assert r["longest_stale_goal_s"]["uav0"] <= LEASE_MS / 1000, r["longest_stale_goal_s"]
    assert r["goals_out_of_order"] == 0 and r["vehicles_lost"] >= 1


def _events(path, *events):
    import json

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps({"wall_s": 0.0, **e}) + "\n" for e in events))


def test_the_goal_check_finds_a_vehicle_that_flies_on_to_a_voided_goal(tmp_path):
    from bench.links import stale_goals

    _events(tmp_path / "events.jsonl", {"event": "lost", "vehicle": "uav0", "time_s": 10.0},
            {"event": "lost", "vehicle": "uav1", "time_s": 10.0}, {"event": "lost", "vehicle": "ugv0", "time_s": 10.0})
    agents = tmp_path / "agents"
    # uav0 flew on for 10 mission seconds after the loss; uav1 held 0.5 s after it
    _events(agents / "uav0.events.jsonl", {"event": "goal", "time_s": 5.0, "task_id": 1, "sent_s": 4.9},
            {"event": "arrived", "time_s": 20.0, "task_id": 1})
    _events(agents / "uav1.events.jsonl", {"event": "goal", "time_s": 5.0, "task_id": 2, "sent_s": 4.9},
            {"event": "allocator_gone", "time_s": 10.5, "task_id": 2},
            {"event": "goal", "time_s": 14.0, "task_id": 5, "sent_s": 13.9})
    # ugv0 was idle at the loss, then started a goal sent before it, and another older still
    _events(agents / "ugv0.events.jsonl", {"event": "goal", "time_s": 12.0, "task_id": 3, "sent_s": 9.0},
            {"event": "goal", "time_s": 13.0, "task_id": 4, "sent_s": 8.0},
            {"event": "goal", "time_s": 16.0, "task_id": 6, "sent_s": 15.0})
    r = stale_goals(tmp_path, ["uav0", "uav1", "ugv0"], speedup=2.0)
    assert r["longest_stale_goal_s"] == {"uav0": 5.0, "uav1": 0.25, "ugv0": 2.0}
    assert r["goals_out_of_order"] == 1
