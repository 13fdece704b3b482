# Thesis reference method: rover in a random ground cell, drone in a random free voxel
# with direct line of sight; reconstruction after every beam.
name: random
seed: 1
beams: 6000
scenario: {map: M0-0, plume: centred}
strategy: {kind: random, sweep: false}
# the thesis' reconstruction (Bresenham beams), heuristic weights and static beams, pinned
# (the defaults are smooth + info with sweeps and exact beams)
reconstruction: {method: tikhonov, r: 1.0, traversal: bresenham}
cost: {c: 3000, d: 0.2, m: 2}
