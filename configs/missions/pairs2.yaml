# Two fixed rover-drone pairs sharing one reconstruction (the demo mission), with the
# default method: the smooth reconstruction and the information planner with sweeps; each
# pair's plan is conditioned on the other's. Five minutes of mission time (beams is only a
# cap) at speedup 5: at 20 the planner's wall time, counted on the mission clock times the
# speedup, left the drones waiting for their next goals (docs/benchmarks.md).
name: pairs2
seed: 1
beams: 100000
max_mission_time_s: 300
scenario: {map: M0-0, plume: centred}
swarm: {mode: pairs, ugvs: 2, uavs: 2}
runtime: {speedup: 5}
