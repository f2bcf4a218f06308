# A scenario file as the base: the bundled stream crossing under three navigation-function gains.
# A scenario is deterministic, so one replicate per cell.
name: stream_crossing_gains
description: stream_crossing.yaml with k = 3, 4, 6
base:
  scenario: stream_crossing    # a bundled scenario name, or a path relative to this file
  params: {duration: 600}
grid:
  controller.k: [3, 4, 6]
