name: emergency_reassign
description: >-
  Two crossing flows (eastbound class 1, northbound class 2). At t = 120 s the operator's scheduled
  change declares NB2 an emergency (class 0): from the next step every other aircraft avoids it and it
  flies direct to its exit fix, ignoring everyone.
units: atc
sector_radius: 60
sensing_range: 20
dt: 1.0
duration: 1800
profile: aircraft
controller: {k: 4, coop_threshold: 0.3, coop_max: 0.05, eps_omega: 0.1, k_phi: 2}
limits: {speed_min: 180, speed_max: 560, turn_rate_max: 3.0}
aircraft:
  - {callsign: EB1, x: -50, y: 4, heading: 90, speed: 450, radius: 2.5, priority: 1, target: {x: 50, y: 4}, arrival_radius: 3, on_arrival: exit}
  - {callsign: EB2, x: -36, y: -4, heading: 90, speed: 450, radius: 2.5, priority: 1, target: {x: 50, y: -4}, arrival_radius: 3, on_arrival: exit}
  - {callsign: EB3, x: -22, y: 4, heading: 90, speed: 450, radius: 2.5, priority: 1, target: {x: 50, y: 4}, arrival_radius: 3, on_arrival: exit}
  - {callsign: NB1, x: -4, y: -50, heading: 0, speed: 420, radius: 2.5, priority: 2, target: {x: -4, y: 50}, arrival_radius: 3, on_arrival: exit}
  - {callsign: NB2, x: 4, y: -38, heading: 0, speed: 420, radius: 2.5, priority: 2, target: {x: 4, y: 50}, arrival_radius: 3, on_arrival: exit}
  - {callsign: NB3, x: -4, y: -26, heading: 0, speed: 420, radius: 2.5, priority: 2, target: {x: -4, y: 50}, arrival_radius: 3, on_arrival: exit}
events:
  - {t: 120, callsign: NB2, priority: 0, mode: emergency}
