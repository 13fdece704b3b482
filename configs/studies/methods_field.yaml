# The methods of methods.yaml (the default with sweeps, the thesis' methods at c = 30) under a
# real sensor's errors: the rlgd100 (its noise floor, +-10 % gain, 1 ppm·m steps, saturation,
# missed returns; docs/method.md) and 0.2 m of hover jitter (our assumption for a drone holding
# position), one hour of mission time each, on the 40 map x plume combinations: 280 runs.
# Give the poses' errors on the command line, e.g.
#   swarm study methods_field --set ugv.gnss=rtk --set uav.gnss=rtk --out runs/methods-rtk
#   swarm study methods_field --set ugv.gnss=standard --set uav.gnss=standard --out runs/methods-gnss
name: methods_field
base: ../sim/info.yaml
set: {beams: 100000, max_mission_time_s: 3600, sensor.spec: rlgd100, uav.hover_jitter_m: 0.2}
grid:
  scenario.map: [M0-0, M1-1, M0-2, M2-0, M2-2]
  scenario.plume: [centred, side, double, layered, layered_double, leak_unstable, leak_neutral, leak_stable]
list:
  - {strategy.kind: info}
  - {strategy.kind: best_beam, reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, cost.c: 30}
  - {strategy.kind: pattern, strategy.patterns: [hourglass_9_4_4], reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, cost.c: 30}
  - {strategy.kind: pattern, strategy.patterns: [cube_9_8_8], reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, cost.c: 30}
  - {strategy.kind: random, reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, seed: 1}
  - {strategy.kind: random, reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, seed: 2}
  - {strategy.kind: random, reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, seed: 3}
