# A free swarm: 3 rovers and 5 drones, any rover works with any drone; each beam goes to
# the rover and drone that can complete it earliest.
name: free_3x5
seed: 1
beams: 300
scenario: {map: M0-0, plume: centred}
strategy: {kind: pattern, patterns: [hourglass_9_4_4], sweep: false}
swarm: {mode: free, ugvs: 3, uavs: 5}
runtime: {speedup: 20}
reconstruction: {method: tikhonov, r: 1.0, traversal: bresenham}   # the thesis' method, pinned
cost: {c: 3000, d: 0.2, m: 2}
