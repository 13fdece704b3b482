# The methods of methods.yaml (the default with sweeps, the thesis' methods at c = 30) under a
# real sensor's errors: the rlgd100 (its noise floor, +-10 % gain drawn once per mission, 1 ppm·m
# steps, saturation, missed returns; docs/method.md) and 0.2 m of hover jitter (our assumption
# for a drone holding position), on the planner issue's 28 scenarios (the 25 thesis scenarios and
# the 3 leaks on M0-0): 196 runs. The default gets one hour, the thesis' methods three (cheap to
# run, and slow to map: "to 0.37" counts a method's whole budget where it never got there).
# Give the poses' errors on the command line, e.g.
#   swarm study methods_field --set ugv.gnss=rtk --set uav.gnss=rtk --out runs/methods-rtk
#   swarm study methods_field --set ugv.gnss=standard --set uav.gnss=standard --out runs/methods-gnss
name: methods_field
base: ../sim/info.yaml
set: {beams: 100000, sensor.spec: rlgd100, uav.hover_jitter_m: 0.2}
grid:
  scenario: [{map: M0-0, plume: centred}, {map: M0-0, plume: side}, {map: M0-0, plume: double},
    {map: M0-0, plume: layered}, {map: M0-0, plume: layered_double}, {map: M1-1, plume: centred},
    {map: M1-1, plume: side}, {map: M1-1, plume: double}, {map: M1-1, plume: layered},
    {map: M1-1, plume: layered_double}, {map: M0-2, plume: centred}, {map: M0-2, plume: side},
    {map: M0-2, plume: double}, {map: M0-2, plume: layered}, {map: M0-2, plume: layered_double},
    {map: M2-0, plume: centred}, {map: M2-0, plume: side}, {map: M2-0, plume: double},
    {map: M2-0, plume: layered}, {map: M2-0, plume: layered_double}, {map: M2-2, plume: centred},
    {map: M2-2, plume: side}, {map: M2-2, plume: double}, {map: M2-2, plume: layered},
    {map: M2-2, plume: layered_double}, {map: M0-0, plume: leak_unstable}, {map: M0-0, plume: leak_neutral},
    {map: M0-0, plume: leak_stable}]
list:
  - {strategy.kind: info, max_mission_time_s: 3600}
  - {strategy.kind: best_beam, reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, cost.c: 30, max_mission_time_s: 10800}
  - {strategy.kind: pattern, strategy.patterns: [hourglass_9_4_4], reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, cost.c: 30, max_mission_time_s: 10800}
  - {strategy.kind: pattern, strategy.patterns: [cube_9_8_8], reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, cost.c: 30, max_mission_time_s: 10800}
  - {strategy.kind: random, reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, seed: 1, max_mission_time_s: 10800}
  - {strategy.kind: random, reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, seed: 2, max_mission_time_s: 10800}
  - {strategy.kind: random, reconstruction.method: tikhonov, reconstruction.traversal: bresenham, strategy.sweep: false, seed: 3, max_mission_time_s: 10800}
