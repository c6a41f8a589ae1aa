# The Bayesian online grid planner (thesis chapter 4, Alg. 11): runs the grid study
# configured under grid.* (see +experiment=ch4) instead of the encounter batch.
defaults:
  - planner_schema
  - _self_

name: bayes_grid
