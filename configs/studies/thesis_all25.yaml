# hourglass_9_4_4 on all 25 scenarios (5 maps x 5 plumes).
name: thesis_all25
base: ../sim/hourglass_9_4_4.yaml
set: {beams: 3000}
grid:
  scenario.map: [M0-0, M1-1, M0-2, M2-0, M2-2]
  scenario.plume: [centred, side, double, layered, layered_double]
