# The thesis' study of the regularisation factor r with random beams (docs/method.md §4).
name: thesis_r
base: ../sim/random.yaml
set: {beams: 3000}
grid:
  reconstruction.r: [0.01, 0.1, 1, 2]
