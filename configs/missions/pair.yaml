# One rover-drone pair on the Zenoh runtime; the same mission as configs/sim/hourglass_9_4_4.yaml
# (same seed), so swarm run and swarm sim can be compared.
name: pair
seed: 1
beams: 200
scenario: {map: M0-0, plume: centred}
strategy: {kind: pattern, patterns: [hourglass_9_4_4], sweep: false}
swarm: {mode: pairs, ugvs: 1, uavs: 1}
runtime: {speedup: 20}
reconstruction: {method: tikhonov, r: 1.0, traversal: bresenham}   # the thesis' method, pinned
cost: {c: 3000, d: 0.2, m: 2}
