name: three_obstacles
description: >-
  Paper Fig. 4 set-up: one agent crosses a workspace holding three static obstacles (class 0) with
  limited sensing; its field ignores whatever lies beyond R_s.
units: unitless
sector_radius: 20
sensing_range: 3
dt: 0.01
duration: 150
profile: unicycle
controller: {law: paper, k: 4, coop_threshold: 0.3, coop_max: 0.05, eps: 0.004, eps_omega: 0.1, k_phi: 2}
limits: {speed_cap_factor: 2.0, turn_rate_max: 229.18}
aircraft:
  - {callsign: AG1, x: -15, y: 0.5, heading: 0, speed: 1, radius: 0.5, priority: 1, target: {x: 15, y: 0, heading: 0}, arrival_radius: 1, on_arrival: hold}
  - {callsign: OB1, x: -7, y: 0, speed: 0, radius: 1.0, priority: 0, mode: obstacle}
  - {callsign: OB2, x: 1, y: 2.5, speed: 0, radius: 1.0, priority: 0, mode: obstacle}
  - {callsign: OB3, x: 7, y: -1.5, speed: 0, radius: 1.0, priority: 0, mode: obstacle}
