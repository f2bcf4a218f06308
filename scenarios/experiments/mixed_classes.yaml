# 40 aircraft in the 60 nm sector, the controlled aircraft dealt among priority classes in exact
# shares (nav_core.generator.with_classes); paired: the same traffic seeds in every cell.
name: mixed_classes
description: one class vs three classes in two mixes, 40 aircraft, paired seeds
seed: 3
replicates: 15
paired: true
base:
  family: sector
  params: {n_aircraft: 40, duration: 1500}
grid:
  classes:
    - {1: 1}
    - {1: 1, 2: 1, 3: 1}
    - {1: 0.6, 2: 0.3, 3: 0.1}
