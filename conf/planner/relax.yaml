# The JAX relaxation of each scenario's MILP (uavjax.plan.relax), planned at step 0 against
# the static boxes, the pop-ups and the intruders' predicted 2-sigma boxes, on a plan grid of
# `step` scenario steps; `verify.sample` of its plans are repaired and certified by SCIP.
# replan > 0 closes the loop (uavjax.plan.closed_loop): every `replan` s the mission is
# re-planned from the current states and predictions, warm-started from the last plan.
defaults:
  - planner_schema
  - _self_

name: relax
step: 5              # plan step, in scenario steps (must divide scenario.horizon)
lookahead: 30.0      # s: how far ahead intruder predictions count
prediction_growth: 0.0  # s: the predicted boxes' 2σ grows this far ahead, then holds (0: all the way)
iterations: 100
restarts: 2
learning_rate: 100.0 # m: the first Adam step's displacement at the horizon
margin: 0.5          # m: how far inside each position constraint the relaxation aims
arrival_offsets: [0, 2]
replan: 0.0          # s between re-plans (a multiple of the plan step, <= lookahead); 0: open loop
replan_iterations: 50
replan_learning_rate: 20.0  # m: a re-plan's first step (it starts from the last plan)
replan_restarts: 3   # the warm start + 2 fresh guesses from the current states
first_restarts: 6    # the closed loop's first plan (no previous plan to start from)
near_term: 10.0      # s: the closed loop ranks by depth into a box, weighted exp(-t / near_term) t s ahead
prediction_tolerance: 0.0  # m: in that rank, so weighted depth into an intruder's predicted box up to this counts as none
