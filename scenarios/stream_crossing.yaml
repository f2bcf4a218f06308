name: stream_crossing
description: >-
  Paper Fig. 5. Four class-1 agents fly east in a parallel stream; agent 5 (class 2) starts south of
  the stream and must cross it to the north. Agents 1-4 do not sense agent 5 (lower priority) and fly
  straight; agent 5 weaves through them.
units: unitless
sector_radius: 20
sensing_range: 3
dt: 0.01
duration: 120
profile: unicycle
controller: {law: paper, k: 4, coop_threshold: 0.3, coop_max: 0.05, eps: 0.004, eps_omega: 0.1, k_phi: 2}
limits: {speed_cap_factor: 2.0, turn_rate_max: 229.18}
aircraft:
  - {callsign: A1, x: -12, y: -5.25, heading: 0, speed: 1, radius: 0.5, priority: 1, target: {x: 12, y: -5.25, heading: 0}, arrival_radius: 1, on_arrival: hold}
  - {callsign: A2, x: -12, y: -1.75, heading: 0, speed: 1, radius: 0.5, priority: 1, target: {x: 12, y: -1.75, heading: 0}, arrival_radius: 1, on_arrival: hold}
  - {callsign: A3, x: -12, y: 1.75, heading: 0, speed: 1, radius: 0.5, priority: 1, target: {x: 12, y: 1.75, heading: 0}, arrival_radius: 1, on_arrival: hold}
  - {callsign: A4, x: -12, y: 5.25, heading: 0, speed: 1, radius: 0.5, priority: 1, target: {x: 12, y: 5.25, heading: 0}, arrival_radius: 1, on_arrival: hold}
  - {callsign: A5, x: 0, y: -12, heading: 90, speed: 1, radius: 0.5, priority: 2, target: {x: 0, y: 12, heading: 90}, arrival_radius: 1, on_arrival: hold}
