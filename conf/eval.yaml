# uavjax eval: sample encounters, track intruders, plan, fly, score.
defaults:
  - eval_schema
  - scenario: encounter
  - planner: choice
  - adsb: default
  - tracking: imm
  - safety: default
  - _self_

n_scenarios: 1024
seed: 0

hydra:
  job:
    chdir: false
