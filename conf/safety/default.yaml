# Separation standards: NMAC 500 ft / 100 ft; DO-365 Phase I well clear 4,000 ft / 450 ft / 35 s.
defaults:
  - safety_schema
  - _self_
