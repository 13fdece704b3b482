# The thesis' methods (as pinned in configs/sim/, with c = 30) against the default, on the
# 25 thesis scenarios and the 3 leaks, 3 hours of mission time each, no sensor noise,
# seeds 1-3 for the random method; info with and without sweeps: 8 runs x 40 scenarios = 320 runs (many hours on 2
# cores). Add `sensor.noise_std` to `set` for a noisy repeat.
name: methods
base: ../sim/info.yaml
set: {beams: 100000, max_mission_time_s: 10800}   # beams: a cap the 3 hours reach first (sweeps read 3-4 a second)
grid:
  scenario.map: [M0-0, M1-1, M0-2, M2-0, M2-2]
  scenario.plume: [centred, side, double, layered, layered_double, leak_unstable, leak_neutral, leak_stable]
list:
  - {strategy.kind: info}
  - {strategy.kind: info, strategy.sweep: false}
  - {strategy.kind: best_beam, reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, cost.c: 30}
  - {strategy.kind: pattern, strategy.patterns: [hourglass_9_4_4], reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, cost.c: 30}
  - {strategy.kind: pattern, strategy.patterns: [cube_9_8_8], reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, cost.c: 30}
  - {strategy.kind: random, reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, seed: 1}
  - {strategy.kind: random, reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, seed: 2}
  - {strategy.kind: random, reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, seed: 3}
