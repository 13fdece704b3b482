# The five patterns at the sizes of configs/sim/ (docs/method.md §6), M0-0/centred.
name: thesis_patterns
base: ../sim/hourglass_9_4_4.yaml
set: {beams: 3000}
list:
  - {strategy.patterns: [hourglass_9_4_4]}
  - {strategy.patterns: [cross_9_4_4]}
  - {strategy.patterns: [inverted_pyramid_9_8_8]}
  - {strategy.patterns: [pyramid_9_8_8]}
  - {strategy.patterns: [cube_9_8_8]}
