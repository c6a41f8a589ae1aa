# uavjax falsify: search the encounter family for the encounters that break the planner.
# The planner worth falsifying is the closed loop (the open loop fails in ~40 % of encounters).
defaults:
  - falsify_schema
  - scenario: encounter
  - planner: relax
  - adsb: default
  - tracking: imm
  - safety: default
  - _self_

seed: 0
planner:
  replan: 5.0

hydra:
  job:
    chdir: false
