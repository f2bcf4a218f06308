# A laptop-sized first batch (8 runs, well under a minute on 2 cores):
#   nfatc batch quick --out results/quick && nfatc report results/quick
name: quick
description: the single-class sector at two densities, 4 seeds each, 10 minutes of traffic
seed: 1
replicates: 4
base:
  family: sector               # nav_core.generator.random_sector
  params:
    duration: 600              # s
grid:
  n_aircraft: [10, 20]
record:
  aircraft: true               # one row per aircraft per run (aircraft.parquet)
  trajectory_every: 30         # s between trajectory samples (trajectories.parquet); omit for none
