# The paper's random holding scene: unitless unicycles, classes 1-3 drawn uniformly, holding at
# their targets (nav_core.generator.holding_scene), at two sizes.
name: holding
description: the paper's holding scene, 15 and 30 agents
seed: 7
replicates: 20
base:
  family: holding
  params: {duration: 100}
grid:
  n_aircraft: [15, 30]
