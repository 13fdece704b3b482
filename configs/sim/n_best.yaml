# The thesis' suggested speed-up of best beam: pick the n best beams (greedily, each pick
# counting as measured for the next), visit them in TSP order, then reconstruct.
name: n_best
seed: 1
beams: 6000
scenario: {map: M0-0, plume: centred}
strategy: {kind: n_best, n: 10, sweep: false}
# the thesis' reconstruction (Bresenham beams), heuristic weights and static beams, pinned
# (the defaults are smooth + info with sweeps and exact beams)
reconstruction: {method: tikhonov, r: 1.0, traversal: bresenham}
cost: {c: 3000, d: 0.2, m: 2}
