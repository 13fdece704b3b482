# Thesis reference method: rover in a random ground cell, drone in a random free voxel
# with direct line of sight; reconstruction after every beam.
name: random
seed: 1
beams: 6000
scenario: {map: M0-0, plume: centred}
strategy: {kind: random}
