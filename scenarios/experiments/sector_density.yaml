# The single-class sector (60 nm, r 2.5 nm, R_s 20 nm, 450 +- 30 kt, exit on arrival) at four
# densities: 80 runs (~5 min on 2 cores).
name: sector_density
description: single-class sector, 10 to 60 aircraft in 60 nm, 20 seeds per density
seed: 2
replicates: 20
base:
  family: sector
  params:
    sector_radius: 60
    clear_seconds: 60          # no pair predicted in LoS within 60 s at t = 0
    duration: 1500
grid:
  n_aircraft: [10, 20, 40, 60]
record:
  aircraft: true
