# The default method: the smooth non-negative reconstruction (lambda by marginal
# likelihood, amplitude-weighted prior, exact beams) and the information planner (A-optimal
# gain per second of mission time, conditioned on every beam planned for any pair), with
# sweeps: the sensor reads while the drone flies. Every key here but beams is a default;
# the file names them so that a reader sees what runs. beams is a cap high enough that the
# hour of mission time ends the run (sweeps give several readings per second).
name: info
seed: 1
beams: 100000
max_mission_time_s: 3600
scenario: {map: M0-0, plume: centred}
reconstruction: {method: smooth, weighted: true, length_m: 4.0, traversal: exact}
strategy: {kind: info, n: 4, sweep: true, search: false, coarse_start: false}
