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
  separation_buffer: 0.0
limits:
  speed_min: 180.0
  speed_max: 562.0
  turn_rate_max: 3.0
  speed_cap_factor: 2.0
aircraft:
- callsign: RND0001
  x: -48.44
  y: -3.605
  heading: 121.07
  speed: 429.8
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 21.968
    y: -46.026
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0002
  x: 28.846
  y: -9.28
  heading: 303.66
  speed: 421.4
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -37.308
    y: 34.773
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0003
  x: 17.341
  y: 22.114
  heading: 266.8
  speed: 423.9
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -47.53
    y: 18.49
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0004
  x: 39.926
  y: -13.348
  heading: 278.67
  speed: 477.9
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -50.997
    y: 0.509
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0005
  x: -18.018
  y: 44.022
  heading: 180.1
  speed: 458.7
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -18.173
    y: -47.652
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0006
  x: -46.792
  y: 24.465
  heading: 138.43
  speed: 476.8
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 17.425
    y: -47.931
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0007
  x: 12.18
  y: -22.934
  heading: 357.49
  speed: 441.0
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 8.968
    y: 50.205
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0008
  x: -31.067
  y: 19.936
  heading: 165.58
  speed: 465.3
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -13.285
    y: -49.239
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0009
  x: -48.092
  y: -15.491
  heading: 50.35
  speed: 423.9
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 24.551
    y: 44.702
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0010
  x: 34.427
  y: 6.022
  heading: 243.94
  speed: 430.0
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -40.708
    y: -30.723
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0011
  x: 0.893
  y: -40.444
  heading: 348.03
  speed: 436.6
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -17.807
    y: 47.79
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0012
  x: -21.185
  y: -5.177
  heading: 138.01
  speed: 453.0
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 17.326
    y: -47.967
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0013
  x: 12.274
  y: -49.841
  heading: 352.49
  speed: 453.4
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -1.013
    y: 50.99
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0014
  x: -48.094
  y: 14.466
  heading: 89.94
  speed: 449.9
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 48.875
    y: 14.567
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0015
  x: 28.491
  y: 31.928
  heading: 255.68
  speed: 445.5
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -49.569
    y: 11.994
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0016
  x: -23.875
  y: 16.643
  heading: 138.01
  speed: 454.5
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 28.915
    y: -42.011
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0017
  x: 13.366
  y: 44.393
  heading: 242.53
  speed: 478.0
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -49.655
    y: 11.634
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0018
  x: -2.163
  y: 27.902
  heading: 225.86
  speed: 447.5
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -48.173
    y: -16.745
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0019
  x: 0.111
  y: -48.432
  heading: 26.09
  speed: 470.2
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 39.582
    y: 32.16
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0020
  x: -48.032
  y: 4.482
  heading: 103.23
  speed: 423.4
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 47.709
    y: -18.022
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0021
  x: -4.961
  y: -31.059
  heading: 13.17
  speed: 443.1
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 13.794
    y: 49.099
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0022
  x: -29.511
  y: -2.99
  heading: 39.26
  speed: 453.6
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 13.201
    y: 49.262
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0023
  x: 26.052
  y: 23.221
  heading: 247.97
  speed: 457.2
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -50.412
    y: -7.723
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0024
  x: -17.484
  y: -17.156
  heading: 106.78
  speed: 435.0
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 38.09
    y: -33.914
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0025
  x: -25.446
  y: -21.872
  heading: 13.34
  speed: 444.0
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -8.331
    y: 50.315
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0026
  x: 39.003
  y: -22.313
  heading: 342.18
  speed: 476.8
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 16.301
    y: 48.325
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0027
  x: 41.267
  y: 10.483
  heading: 296.21
  speed: 458.9
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -26.261
    y: 43.719
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0028
  x: -30.122
  y: -37.036
  heading: 355.75
  speed: 455.1
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -35.588
    y: 36.531
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0029
  x: 19.403
  y: -25.797
  heading: 294.85
  speed: 423.9
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -50.57
    y: 6.61
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0030
  x: 28.833
  y: -45.508
  heading: 341.83
  speed: 423.1
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -2.821
    y: 50.922
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0031
  x: 0.446
  y: -23.411
  heading: 45.6
  speed: 432.7
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 46.266
    y: 21.459
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0032
  x: 19.566
  y: -41.834
  heading: 345.64
  speed: 428.3
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -4.159
    y: 50.83
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0033
  x: -17.921
  y: -40.219
  heading: 39.57
  speed: 479.0
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 40.71
    y: 30.72
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0034
  x: 11.273
  y: -33.019
  heading: 300.32
  speed: 420.2
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -50.891
    y: 3.335
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0035
  x: 24.779
  y: -31.851
  heading: 330.29
  speed: 442.0
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -20.138
    y: 46.856
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0036
  x: 31.35
  y: -37.28
  heading: 358.57
  speed: 423.5
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 29.376
    y: 41.69
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0037
  x: -32.532
  y: 5.802
  heading: 52.09
  speed: 458.4
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 20.163
    y: 46.845
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0038
  x: -5.388
  y: 35.389
  heading: 158.38
  speed: 422.8
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 26.018
    y: -43.864
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0039
  x: -9.688
  y: 23.163
  heading: 204.96
  speed: 424.1
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -36.868
    y: -35.238
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0040
  x: -40.06
  y: -20.953
  heading: 99.6
  speed: 424.8
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 37.89
    y: -34.137
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0041
  x: 46.212
  y: -26.285
  heading: 302.63
  speed: 436.3
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -41.384
    y: 29.806
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0042
  x: 33.816
  y: 17.791
  heading: 285.06
  speed: 454.6
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -35.636
    y: 36.484
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0043
  x: 7.881
  y: 33.129
  heading: 179.13
  speed: 468.3
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 9.149
    y: -50.173
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0044
  x: 34.983
  y: 38.542
  heading: 211.86
  speed: 436.0
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -18.509
    y: -47.523
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0045
  x: 21.527
  y: -3.883
  heading: 342.2
  speed: 437.0
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 3.957
    y: 50.846
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0046
  x: 6.38
  y: 24.391
  heading: 156.93
  speed: 469.5
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 33.242
    y: -38.678
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0047
  x: 23.442
  y: -15.931
  heading: 270.52
  speed: 464.8
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -48.66
    y: -15.271
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0048
  x: 47.124
  y: -0.288
  heading: 231.24
  speed: 427.6
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: -13.711
    y: -49.122
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0049
  x: -35.57
  y: -27.837
  heading: 35.67
  speed: 468.4
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 18.525
    y: 47.517
  arrival_radius: 5.0
  on_arrival: exit
- callsign: RND0050
  x: -0.356
  y: 44.672
  heading: 161.0
  speed: 469.9
  radius: 2.5
  priority: 1
  mode: normal
  target:
    x: 29.377
    y: -41.689
  arrival_radius: 5.0
  on_arrival: exit
events: []
