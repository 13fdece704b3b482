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
