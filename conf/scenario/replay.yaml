# Intruders from a recorded ADS-B file: CSV or CSV.gz in OpenSky's REST / the traffic
# library's columns, OpenSky history state vectors, parquet, or the traffic library's JSON
# (docs/models.md, "Recordings"). An aircraft not reported for over `flight_gap` s starts
# a new flight.
# placement: in_place puts the UAV airspace where the traffic is, around `reference`
# (lat deg, lon deg, alt m) or, when it is empty, on the busiest box of the airspace's
# size within the altitude `band` (m), with the aircraft that pass through it as the
# intruders; transplant moves recorded tracks within the band onto the UAV routes with
# the encounter family's miss distances (miss_distance, miss_vertical).
# The bundled file is a small synthetic example in that format: point `recording` at a
# real recording for real traffic.
defaults:
  - scenario_schema
  - _self_

family: replay
dim: 3
recording: data/adsb_example.csv
reference: []
placement: in_place
band: [0.0, 1500.0]
flight_gap: 600.0
airspace: [6000.0, 6000.0, 1500.0]
uav_altitude: [100.0, 600.0]
n_intruders: [0, 6]
horizon: 120
