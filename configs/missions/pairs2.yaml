# Two fixed rover-drone pairs sharing one reconstruction (the demo mission), with the
# default method: the smooth reconstruction and the information planner; each pair's
# plan is conditioned on the other's.
name: pairs2
seed: 1
beams: 300
scenario: {map: M0-0, plume: centred}
swarm: {mode: pairs, ugvs: 2, uavs: 2}
runtime: {speedup: 20}
