# The default method: the smooth non-negative reconstruction (lambda by marginal
# likelihood, amplitude-weighted prior) and the information planner (A-optimal gain per
# second of mission time, conditioned on every beam planned for any pair). Every key here
# is a default; the file names them so that a reader sees what runs.
name: info
seed: 1
beams: 6000
max_mission_time_s: 3600
scenario: {map: M0-0, plume: centred}
reconstruction: {method: smooth, weighted: true, length_m: 4.0}
strategy: {kind: info, n: 4}
