# The JAX relaxation of each scenario's MILP (uavjax.plan.relax), planned once at step 0 against
# the static boxes, the pop-ups and the intruders' predicted 2-sigma boxes, on a plan grid of
# `step` scenario steps; `verify.sample` of its plans are repaired and certified by SCIP.
defaults:
  - planner_schema
  - _self_

name: relax
step: 5              # plan step, in scenario steps (must divide scenario.horizon)
lookahead: 30.0      # s: how far ahead intruder predictions count
iterations: 100
restarts: 2
learning_rate: 100.0 # m: the first Adam step's displacement at the horizon
margin: 0.5          # m: how far inside each position constraint the relaxation aims
arrival_offsets: [0, 2]
