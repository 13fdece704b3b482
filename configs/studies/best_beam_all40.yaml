# The best thesis method (best beam with c = 30, docs/results.md) on every map x plume, one
# pair, six hours of mission time: the reference for info_all40.yaml.
name: best_beam_all40
base: ../sim/best_beam.yaml
set: {beams: 20000, max_mission_time_s: 21600, cost.c: 30}
grid:
  scenario.map: [M0-0, M1-1, M0-2, M2-0, M2-2]
  scenario.plume: [centred, side, double, layered, layered_double, leak_unstable, leak_neutral, leak_stable]
