# The closed loop of planner=relax with the TRUE intruder paths (perfect surveillance, no 2-sigma):
# the floor against which the tracked loop's NMACs are measured (uavjax.plan.closed_loop).
defaults:
  - relax
  - _self_

name: oracle
replan: 5.0
