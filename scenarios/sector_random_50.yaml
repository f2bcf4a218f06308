name: sector_random_50
description: '50 aircraft, seed 1: random entry/exit fixes in a 60 nm sector'
units: atc
sector_radius: 60.0
sensing_range: 20.0
dt: 1.0
duration: 3600.0
profile: aircraft
controller:
  k: 4.0
  coop_threshold: 0.3
  coop_max: 0.05
  eps_omega: 0.1
  k_phi: 2.0
limits:
  speed_min: 180.0
  speed_max: 562.0
  turn_rate_max: 3.0
  speed_cap_factor: 2.0
aircraft:
- callsign: RND0001
  x: -41.078
  y: -3.057
  heading: 108.03
  speed: 436.7
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 41.333
    y: -29.876
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0002
  x: 42.392
  y: -13.638
  heading: 283.0
  speed: 474.8
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -50.403
    y: 7.781
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0003
  x: 23.443
  y: 29.895
  heading: 212.18
  speed: 450.9
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -23.761
    y: -45.127
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0004
  x: -14.715
  y: 35.951
  heading: 157.84
  speed: 438.2
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 19.168
    y: -47.261
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0005
  x: -40.652
  y: 21.255
  heading: 124.76
  speed: 430.5
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 38.374
    y: -33.593
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0006
  x: 20.097
  y: -37.839
  heading: 324.62
  speed: 449.1
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -33.86
    y: 38.138
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0007
  x: -34.321
  y: -11.055
  heading: 21.36
  speed: 442.6
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -10.475
    y: 49.913
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0008
  x: 46.644
  y: 8.158
  heading: 263.99
  speed: 457.4
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -50.956
    y: -2.114
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0009
  x: 1.041
  y: -47.136
  heading: 327.04
  speed: 449.9
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -45.034
    y: 23.936
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0010
  x: -48.476
  y: -11.845
  heading: 116.76
  speed: 422.2
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 20.571
    y: -46.667
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0011
  x: -22.637
  y: 41.341
  heading: 162.0
  speed: 470.0
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 7.194
    y: -50.49
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0012
  x: 9.458
  y: -38.406
  heading: 340.03
  speed: 423.1
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -21.33
    y: 46.325
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0013
  x: -46.99
  y: 14.134
  heading: 95.7
  speed: 469.7
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 50.812
    y: 4.371
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0014
  x: 30.199
  y: 33.841
  heading: 245.63
  speed: 468.8
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -50.918
    y: -2.899
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0015
  x: 11.828
  y: 39.283
  heading: 206.81
  speed: 475.4
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -29.168
    y: -41.836
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0016
  x: -3.413
  y: 44.029
  heading: 131.86
  speed: 459.9
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 50.798
    y: -4.539
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0017
  x: -7.293
  y: 37.706
  heading: 153.73
  speed: 429.6
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 31.216
    y: -40.33
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0018
  x: -39.929
  y: 3.726
  heading: 86.76
  speed: 446.5
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 50.231
    y: 8.823
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0019
  x: 45.192
  y: -5.497
  heading: 318.7
  speed: 446.4
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -4.285
    y: 50.82
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0020
  x: -7.175
  y: -44.915
  heading: 52.16
  speed: 457.9
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 50.999
    y: 0.281
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0021
  x: 24.884
  y: 39.569
  heading: 239.35
  speed: 442.9
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -50.731
    y: -5.23
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0022
  x: -25.999
  y: -25.511
  heading: 84.22
  speed: 460.5
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 47.696
    y: -18.057
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0023
  x: 34.382
  y: -19.669
  heading: 249.42
  speed: 432.2
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -27.551
    y: -42.918
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0024
  x: 40.751
  y: 10.352
  heading: 305.95
  speed: 441.2
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -12.983
    y: 49.32
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0025
  x: -39.336
  y: 10.275
  heading: 118.1
  speed: 452.6
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 39.753
    y: -31.948
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0026
  x: 40.2
  y: 16.607
  heading: 291.07
  speed: 445.7
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -27.748
    y: 42.791
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0027
  x: -31.45
  y: -38.669
  heading: 26.37
  speed: 427.4
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 12.269
    y: 49.502
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0028
  x: 26.251
  y: -34.903
  heading: 7.69
  speed: 477.9
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 35.858
    y: 36.266
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0029
  x: -39.885
  y: -26.358
  heading: 96.87
  speed: 461.5
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 36.545
    y: -35.573
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0030
  x: 20.659
  y: -44.172
  heading: 13.74
  speed: 470.0
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 39.378
    y: 32.409
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0031
  x: -14.866
  y: -33.363
  heading: 48.1
  speed: 441.4
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 46.258
    y: 21.477
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0032
  x: 16.703
  y: 43.473
  heading: 193.83
  speed: 476.7
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -6.457
    y: -50.59
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0033
  x: 34.859
  y: 19.609
  heading: 209.55
  speed: 468.7
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -5.03
    y: -50.751
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0034
  x: 36.343
  y: 1.621
  heading: 292.07
  speed: 478.8
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -39.436
    y: 32.339
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0035
  x: -25.361
  y: -33.002
  heading: 59.11
  speed: 431.8
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 49.605
    y: 11.845
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0036
  x: 35.238
  y: -8.186
  heading: 248.45
  speed: 448.6
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -35.855
    y: -36.268
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0037
  x: 32.649
  y: -25.419
  heading: 283.34
  speed: 443.2
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -50.685
    y: -5.657
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0038
  x: -23.476
  y: -44.993
  heading: 61.23
  speed: 456.8
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 50.826
    y: -4.204
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0039
  x: 16.908
  y: -32.264
  heading: 299.8
  speed: 435.0
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -50.598
    y: 6.392
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0040
  x: -27.082
  y: 27.032
  heading: 100.46
  speed: 426.0
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 49.336
    y: 12.923
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0041
  x: 18.026
  y: 37.431
  heading: 237.95
  speed: 448.6
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -50.693
    y: -5.592
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0042
  x: 12.581
  y: -46.966
  heading: 333.3
  speed: 458.4
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -31.291
    y: 40.272
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0043
  x: 44.796
  y: 22.9
  heading: 270.42
  speed: 443.0
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -45.233
    y: 23.557
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0044
  x: -21.075
  y: -39.259
  heading: 52.96
  speed: 479.2
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 49.121
    y: 13.715
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0045
  x: 37.371
  y: 34.266
  heading: 228.02
  speed: 444.4
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -38.233
    y: -33.753
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0046
  x: -31.789
  y: 38.297
  heading: 138.28
  speed: 438.0
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 35.232
    y: -36.875
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0047
  x: 39.733
  y: 26.49
  heading: 238.26
  speed: 468.8
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -44.204
    y: -25.436
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0048
  x: -11.031
  y: 44.915
  heading: 162.32
  speed: 448.0
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 18.446
    y: -47.547
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0049
  x: -2.195
  y: -38.544
  heading: 32.9
  speed: 436.4
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 41.721
    y: 29.332
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0050
  x: -20.393
  y: 33.113
  heading: 119.69
  speed: 437.2
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 50.475
    y: -7.299
  arrival_radius: 5.0
  on_arrival: exit
events: []
