# The thesis' methods (as pinned in configs/sim/, with c = 30) against the default, on the
# 25 thesis scenarios and the 3 leaks (and the leaks on the other four maps), 3 hours of
# mission time each, without sensor noise and with noise of 2 % of the scenario's median beam
# (sensor.noise_rel), seeds 1-3 for the random method; info with and without sweeps:
# 8 runs x 40 scenarios x 2 noise levels = 640 runs (a day of CPU: with other runs beside them,
# a 3-hour run of info took 3-4 minutes, the cube's 1-3 at its 6000 beams, the others seconds).
# Read it with python bench/methods_table.py <folder> (a table per noise level).
name: methods
base: ../sim/info.yaml
set: {beams: 100000, max_mission_time_s: 10800}   # beams: a cap the 3 hours reach first (sweeps read 3-4 a second)
grid:
  scenario.map: [M0-0, M1-1, M0-2, M2-0, M2-2]
  scenario.plume: [centred, side, double, layered, layered_double, leak_unstable, leak_neutral, leak_stable]
  sensor.noise_rel: [0, 0.02]
list:
  - {strategy.kind: info}
  - {strategy.kind: info, strategy.sweep: false}
  - {strategy.kind: best_beam, reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, cost.c: 30}
  - {strategy.kind: pattern, strategy.patterns: [hourglass_9_4_4], reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, cost.c: 30}
  - {strategy.kind: pattern, strategy.patterns: [cube_9_8_8], reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, cost.c: 30}
  - {strategy.kind: random, reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, seed: 1}
  - {strategy.kind: random, reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, seed: 2}
  - {strategy.kind: random, reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, seed: 3}
