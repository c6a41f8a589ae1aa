# Baseline: fly the predefined straight path start -> goal at cruise speed.
defaults:
  - planner_schema
  - _self_

name: straight
