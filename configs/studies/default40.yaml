# The default method alone (sweeps, exact beams, smooth estimate, information planner) on
# every map x plume: one pair, no sensor noise, 20 minutes of mission time each, seed 1.
# 40 runs; about 85 s each on one core of the 2-core machine (docs/results.md).
name: default40
base: ../sim/info.yaml
set: {beams: 100000, max_mission_time_s: 1200}
grid:
  scenario.map: [M0-0, M1-1, M0-2, M2-0, M2-2]
  scenario.plume: [centred, side, double, layered, layered_double, leak_unstable, leak_neutral, leak_stable]
