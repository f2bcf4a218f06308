# The holding scene in ATC units with the aircraft profile (R_w 100 nm, 450 kt, hold on arrival).
name: holding_aircraft
description: the holding scene flown by aircraft, 30 of them, classes 1-3
seed: 8
replicates: 10
base:
  family: holding_aircraft
  params: {n_aircraft: 30, duration: 1800}
