# The discrete-choice planner (uavjax.plan.choice): per box and step a face, per vehicle
# pair a separation face, the arrival step, read off paths and improved by rounds of exact
# LPs (interior point), all batched. Its plans meet every constraint exactly as they come
# out (planned `margin` inside, checked without it), so `verify.sample` of them are
# certified by SCIP with no repair. Closed loop by default (uavjax.plan.closed_loop): every
# `replan` s it re-plans from the current states and tracks, starting from its last plan
# (choice.replan); replan: 0 plans once at step 0 and flies it open loop. Its rounds are
# uavjax.plan.choice.ChoiceConfig's defaults.
defaults:
  - planner_schema
  - _self_

name: choice
step: 5              # plan step, in scenario steps (must divide scenario.horizon)
lookahead: 30.0      # s: how far ahead intruder predictions count
prediction_growth: 0.0  # s: the predicted boxes' 2σ grows this far ahead, then holds (0: all the way)
margin: 0.5          # m: how far inside each position constraint the plan is made
replan: 5.0          # s between re-plans (a multiple of the plan step, <= lookahead); 0: open loop
