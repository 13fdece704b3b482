# The thesis' suggested speed-up of best beam: pick the n best beams (greedily, each pick
# counting as measured for the next), visit them in TSP order, then reconstruct.
name: n_best
seed: 1
beams: 6000
scenario: {map: M0-0, plume: centred}
strategy: {kind: n_best, n: 10}
# the thesis' reconstruction and heuristic weights, pinned (the defaults are smooth + info)
reconstruction: {method: tikhonov, r: 1.0}
cost: {c: 3000, d: 0.2, m: 2}
