# Two fixed rover-drone pairs sharing one reconstruction (the demo mission).
name: pairs2
seed: 1
beams: 200
scenario: {map: M0-0, plume: centred}
strategy: {kind: pattern, patterns: [hourglass_9_4_4]}
swarm: {mode: pairs, ugvs: 2, uavs: 2}
runtime: {speedup: 20}
