# @package _global_
# Thesis chapter 4: the Bayesian online grid planner on the easy / medium / hard
# scenarios and randomised variants, the window solved by the MILP, value iteration and
# Floyd-Warshall side by side: `uavjax eval +experiment=ch4`.
study: ch4

grid:
  scenarios: [easy, medium, hard]
  variants: 3
  methods: [milp, dp, floyd]
