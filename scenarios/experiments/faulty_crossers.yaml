# 40 aircraft plus faulty crossers (class 0, straight lines through the sector at 400-500 kt).
name: faulty_crossers
description: faulty crossers through a 40-aircraft sector
seed: 4
replicates: 15
base:
  family: faulty               # nav_core.generator.faulty_sector
  params: {n_aircraft: 40, clear_time: 60}
grid:
  crossers: [1, 2, 4]
