# The chapter-3 receding-horizon loop (thesis 3.2.1-3.3.1): runs the closed-loop formation
# study configured under horizon.* (see +experiment=ch3_formations) instead of the
# encounter batch; each per-step plan is solved by SCIP and certified.
defaults:
  - planner_schema
  - _self_

name: horizon
