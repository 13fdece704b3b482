# The default method with one pair, 4 fixed pairs and a free swarm of 4 rovers and 4
# drones (any rover with any drone), on two maps and three plumes: 15 minutes of mission
# time each, no sensor noise, seed 1. 18 runs; about 10 minutes with --jobs 2 on the
# 2-core machine (docs/results.md, "The fleet").
name: fleet
base: ../sim/info.yaml
set: {beams: 100000, max_mission_time_s: 900}
grid:
  scenario.map: [M0-0, M2-2]
  scenario.plume: [centred, double, leak_neutral]
list:
  - {swarm.ugvs: 1, swarm.uavs: 1}
  - {swarm.ugvs: 4, swarm.uavs: 4}
  - {swarm.ugvs: 4, swarm.uavs: 4, swarm.mode: free}
