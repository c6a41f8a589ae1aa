# The same family in the plane: every aircraft at one altitude.
defaults:
  - encounter
  - _self_

dim: 2
airspace: [2500.0, 2500.0]
