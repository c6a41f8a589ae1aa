# @package _global_
# Thesis chapter 3: linear, triangle and trapezoid formations of three UAVs through fixed
# boxes and two crossing intruders, formation released while danger is sensed (scenario 1)
# or held (scenario 2), Method 1 (the whole airspace every step) against Method 2 (the
# fast-dynamic finite horizon): `uavjax eval +experiment=ch3_formations`.
study: ch3_formations

horizon:
  formations: [linear, triangle, trapezoid]
  scenarios: [1, 2]
  methods: [dynamic, fixed]
  n_uavs: 3
  min_separation: 75.0
  loop:
    threat_radius: 75.0
    adsb_range: 800.0
    lookahead: 30.0
    q1: 10.0
    r: 1.05
    q2: 16.0
    q3: 5.0
    q4: 10.0
