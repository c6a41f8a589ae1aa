# uavjax risk: P(NMAC) of the planner on the encounter family by adaptive importance
# sampling (uavjax.studies.importance): cross-entropy rounds fit a proposal over the
# intruders' geometry draws, then importance.samples scenarios of it are flown and weighed.
# The planner is the eval's default, the closed loop.
defaults:
  - risk_schema
  - scenario: encounter
  - planner: choice
  - adsb: default
  - tracking: imm
  - safety: default
  - _self_

seed: 0

hydra:
  job:
    chdir: false
