# @package _global_
# Thesis chapter 2: potential field, Floyd-Warshall, genetic algorithm, MSLAP, A*, Dijkstra,
# value iteration, Q-learning and the grid MILP on three layouts x 800 / 80,000 / 8,000,000
# cells, every path held against the certified optimum: `uavjax eval +experiment=ch2`.
study: ch2

ch2:
  layouts: [1, 2, 3]
  sizes: [800, 80000, 8000000]
  repeats: 3
