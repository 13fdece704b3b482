# Thesis method: score every beam from any ground cell to any top-layer voxel with the
# heuristic K, measure the best one, reconstruct after every beam.
name: best_beam
seed: 1
beams: 6000
scenario: {map: M0-0, plume: centred}
strategy: {kind: best_beam, sweep: false}
# the thesis' reconstruction (Bresenham beams), heuristic weights and static beams, pinned
# (the defaults are smooth + info with sweeps and exact beams)
reconstruction: {method: tikhonov, r: 1.0, traversal: bresenham}
cost: {c: 3000, d: 0.2, m: 2}
