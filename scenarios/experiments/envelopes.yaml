# Flight envelopes (nav_core.generator.ENVELOPES) and controller laws on the same traffic
# (paired seeds): default / tight / legacy x envelope / paper law.
name: envelopes
description: the three named envelopes and both laws, 40 aircraft, paired seeds
seed: 10
replicates: 10
paired: true
base:
  family: sector
  params: {n_aircraft: 40, duration: 1500}
grid:
  envelope: [default, tight, legacy]
  law: [envelope, paper]
