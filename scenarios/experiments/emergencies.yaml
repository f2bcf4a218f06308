# 40 aircraft, some turned into emergencies (class 0, mode emergency) mid-run at times in the window.
name: emergencies
description: mid-run emergencies in a 40-aircraft sector, early or late
seed: 5
replicates: 15
base:
  family: emergency            # nav_core.generator.emergency_sector
  params: {n_aircraft: 40}
grid:
  emergencies: [1, 3]
  window: [[60, 300], [300, 600]]
