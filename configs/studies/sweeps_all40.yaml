# The default method (sweeps, exact beams) against the same planner without sweeps on the
# thesis' Bresenham beams (the previous default), on every map x plume: one pair, no
# sensor noise, 20 minutes of mission time each (sweeps reach 0.37 within minutes; the
# hour-long runs of info_all40.yaml cost ten times the CPU). 80 runs.
name: sweeps_all40
base: ../sim/info.yaml
set: {beams: 100000, max_mission_time_s: 1200}
grid:
  scenario.map: [M0-0, M1-1, M0-2, M2-0, M2-2]
  scenario.plume: [centred, side, double, layered, layered_double, leak_unstable, leak_neutral, leak_stable]
list:
  - {strategy.sweep: true}
  - {strategy.sweep: false, reconstruction.traversal: bresenham}
