# uavjax falsify: search the encounter family for the encounters that break the planner.
# The planner worth falsifying is the default closed loop (the open loop fails in ~40 % of
# encounters). falsify.method: gradient (the default), cem (the cross-entropy method) or mc.
defaults:
  - falsify_schema
  - scenario: encounter
  - planner: choice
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
