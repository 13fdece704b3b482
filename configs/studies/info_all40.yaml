# The default method (smooth + info) on every map x plume: the thesis' 25 scenarios and
# the three leaks, one pair, one hour of mission time.
name: info_all40
base: ../sim/info.yaml
set: {beams: 100000, max_mission_time_s: 3600}
grid:
  scenario.map: [M0-0, M1-1, M0-2, M2-0, M2-2]
  scenario.plume: [centred, side, double, layered, layered_double, leak_unstable, leak_neutral, leak_stable]
