# Dense matched traffic (the layout of the BlueSky comparison, nav_core.generator.matched_traffic):
# sector 60 sqrt(N/50) nm, fixes on the ring R - 5 nm, own entry-exit chords, starts >= 7.5 nm apart
# with no LoS within 60 s flying straight, 250-450 kt, exit within 5 nm of the fix.
name: matched_traffic
description: matched chords, 50 to 200 aircraft at constant density
seed: 6
replicates: 5
base:
  family: matched
  params: {duration: 900}
grid:
  n_aircraft: [50, 100, 200]
