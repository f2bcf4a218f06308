name: faulty_intruder
description: >-
  An eastbound flow of five class-1 aircraft, 12 nm in trail, is crossed by a faulty aircraft
  (class 0: it keeps its speed and heading and cannot steer) flying north through the flow. The flow
  opens a gap around it; its own path stays exactly straight, and nobody may lose separation with it.
units: atc
sector_radius: 60
sensing_range: 20
dt: 1.0
duration: 1800
profile: aircraft
controller: {k: 4, coop_threshold: 0.3, coop_max: 0.05, eps_omega: 0.1, k_phi: 2}
limits: {speed_min: 180, speed_max: 560, turn_rate_max: 3.0}
aircraft:
  - {callsign: EB1, x: -50, y: 0, heading: 90, speed: 450, radius: 2.5, priority: 1, target: {x: 50, y: 0}, arrival_radius: 3, on_arrival: exit}
  - {callsign: EB2, x: -38, y: 0, heading: 90, speed: 450, radius: 2.5, priority: 1, target: {x: 50, y: 0}, arrival_radius: 3, on_arrival: exit}
  - {callsign: EB3, x: -26, y: 0, heading: 90, speed: 450, radius: 2.5, priority: 1, target: {x: 50, y: 0}, arrival_radius: 3, on_arrival: exit}
  - {callsign: EB4, x: -14, y: 0, heading: 90, speed: 450, radius: 2.5, priority: 1, target: {x: 50, y: 0}, arrival_radius: 3, on_arrival: exit}
  - {callsign: EB5, x: -2, y: 0, heading: 90, speed: 450, radius: 2.5, priority: 1, target: {x: 50, y: 0}, arrival_radius: 3, on_arrival: exit}
  - {callsign: FLT1, x: 10, y: -52, heading: 0, speed: 450, radius: 2.5, priority: 0, mode: faulty}
