# uavjax eval: sample encounters, track intruders, plan, fly, score.
defaults:
  - eval_schema
  - scenario: encounter
  - planner: relax
  - adsb: default
  - tracking: imm
  - safety: default
  - _self_

n_scenarios: 4096
seed: 0

hydra:
  job:
    chdir: false
