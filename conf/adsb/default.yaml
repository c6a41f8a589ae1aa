# ADS-B reports: 1 Hz, NACp 9 (30 m 95 % bound), NACv 2 (3 m/s), 5 % bursty dropouts.
defaults:
  - adsb_schema
  - _self_
