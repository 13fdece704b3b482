# Thesis method: the pyramid_9_8_8 pattern (docs/method.md §6), fitted at every position; the
# placement with the lowest heuristic cost K is measured, then the plume is reconstructed.
name: pyramid_9_8_8
seed: 1
beams: 6000
scenario: {map: M0-0, plume: centred}
strategy:
  kind: pattern
  patterns: [pyramid_9_8_8]
  sweep: false
# the thesis' reconstruction (Bresenham beams), heuristic weights and static beams, pinned
# (the defaults are smooth + info with sweeps and exact beams)
reconstruction: {method: tikhonov, r: 1.0, traversal: bresenham}
cost: {c: 3000, d: 0.2, m: 2}
