# Four fixed rover-drone pairs over the whole area; each beam goes to the pair that can
# finish it first.
name: pairs4
seed: 1
beams: 400
scenario: {map: M0-0, plume: centred}
strategy: {kind: pattern, patterns: [hourglass_9_4_4], sweep: false}
swarm: {mode: pairs, ugvs: 4, uavs: 4}
runtime: {speedup: 20}
reconstruction: {method: tikhonov, r: 1.0, traversal: bresenham}   # the thesis' method, pinned
cost: {c: 3000, d: 0.2, m: 2}
