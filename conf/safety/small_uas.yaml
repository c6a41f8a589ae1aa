# The small-UAS well clear of ASTM F3442/F3442M (detect-and-avoid performance for small
# UAS; also ACAS sXu's): a cylinder of 2,000 ft horizontally and 250 ft vertically, no
# time term. NMAC as in the default (500 ft / 100 ft).
defaults:
  - safety_schema
  - _self_

well_clear_horizontal: 609.6
well_clear_vertical: 76.2
well_clear_tau: 0.0
