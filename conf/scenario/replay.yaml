# Intruders taken from a recorded ADS-B track file (OpenSky/traffic CSV columns),
# converted to ENU about `reference` (lat deg, lon deg, alt m; empty: the first row).
# The bundled file is a small synthetic example in that format: point `recording` at a
# real recording for real traffic.
defaults:
  - scenario_schema
  - _self_

family: replay
dim: 3
recording: data/adsb_example.csv
reference: []
airspace: [6000.0, 6000.0, 1500.0]
uav_altitude: [100.0, 600.0]
n_intruders: [0, 6]
horizon: 120
