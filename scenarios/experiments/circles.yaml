# Exact antipodal circles (symmetric: everyone meets in the middle at once).  The seed only
# rotates the picture, so two replicates are enough.
name: circles
description: antipodal circles of 4 to 16 agents, unitless and ATC
seed: 9
replicates: 2
base:
  family: circle               # nav_core.generator.antipodal_circle
grid:
  units: [unitless, atc]
  n_aircraft: [4, 8, 12, 16]
