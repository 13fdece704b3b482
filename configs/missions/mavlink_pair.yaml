# One pair whose rover and drone are MAVLink autopilots over UDP. swarm run starts a PX4
# emulator (sim/autopilot) for each: drone = instance 0 (udp 14540), rover = instance 1
# (udp 14541). Against real vehicles set runtime.emulate: false and run one
# `swarm agent` per vehicle (docs/deploy.md).
name: mavlink_pair
seed: 1
beams: 20
scenario: {map: M0-0, plume: centred}
strategy: {kind: pattern, patterns: [hourglass_9_4_4], sweep: false}
swarm: {mode: pairs, ugvs: 1, uavs: 1}
runtime: {speedup: 10, driver: mavlink, emulate: true}
reconstruction: {method: tikhonov, r: 1.0, traversal: bresenham}   # the thesis' method, pinned
cost: {c: 3000, d: 0.2, m: 2}
