# Thesis method: score every beam from any ground cell to any top-layer voxel with the
# heuristic K, measure the best one, reconstruct after every beam.
name: best_beam
seed: 1
beams: 6000
scenario: {map: M0-0, plume: centred}
strategy: {kind: best_beam}
