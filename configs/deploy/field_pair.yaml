# One real rover-drone pair in the field (docs/deploy.md). Every agent loads this same file.
# The mission frame is ENU: x east, y north, metres from the map's south-west corner; the
# map PNG must be drawn north-up. Each vehicle's autopilot must boot (set its EKF origin)
# standing on its start cell: rover 0 at ugv_starts_m[0], drone 0 on the pad beside it.
name: field_pair
seed: 1
beams: 400
scenario: {map: M0-0, plume: null}           # replace map with your site's .png (200x200, gray/10 = m);
                                              # no plume: the field's is what is to be measured
strategy: {kind: best_beam}
cost: {c: 30}                                 # docs/results.md: the thesis' c = 3000 over-exploits
swarm: {mode: pairs, ugvs: 1, uavs: 1, ugv_starts_m: [[1.5, 1.5]]}
time: {model: kinematic}
ugv: {gnss: rtk}                              # what the vehicles' fixes carry (sim/gnss.py): the field's
uav: {speed_mps: 2.0, flight_time_s: 1080, reserve_s: 180, swap_s: 300, gnss: rtk}
                                              # poses are the autopilots' own; `swarm sim` of this
                                              # file simulates these errors (a plain GPS: standard)
runtime:
  speedup: 1                                  # real vehicles: real time
  driver: mavlink
  emulate: false                              # real autopilots: no emulators
  link_timeout_s: 3
  task_timeout_s: 300
  sensor: device                              # the rover's TDLAS, through agents/drivers/tdlas.py
  tdlas_link: serial:/dev/ttyUSB0:115200      # on the rover's computer; or tcp:HOST:PORT, udp:HOST:PORT
  tdlas_timeout_s: 2                          # no valid line for 2 s: the rover is out until it reads
# sensor: {spec: rlgd100}                     # name your device's datasheet (swarm/sensors.py): the
                                              # estimate's noise level follows from it
