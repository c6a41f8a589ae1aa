# Randomised encounters (the default): 1-5 UAVs crossing the airspace, 0-8 intruders on
# straight, turning or accelerating tracks, static no-fly boxes and pop-up threats.
defaults:
  - scenario_schema
  - _self_

family: encounter
dim: 3
