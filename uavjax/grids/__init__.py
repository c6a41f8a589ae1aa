"""Grids: Moving AI maps and one huge grid planned with scipy (`maps`), the DBVF and the
Bayesian risk weights in JAX (`risk`), the online grid planner of thesis Alg. 11, and the
planners of the thesis's chapter-2 comparison on its layouts (`layouts`): `search` (A*,
Dijkstra), `allpairs` (Floyd-Warshall, value iteration), `reactive` (potential field,
MSLAP), `learning` (genetic algorithm, Q-learning), `flow` (the grid MILP), each a
`plan(problem, cfg) -> paths.GridPath`."""

from .._lazy import exports

__getattr__, __dir__, __all__ = exports(__name__, {
    ".allpairs": ("FloydConfig", "ValueConfig", "floyd", "floyd_warshall", "value_iteration"),
    ".flow": ("MilpConfig", "milp"),
    ".layouts": ("layout", "picture"),
    ".learning": ("GeneticConfig", "QConfig", "genetic", "q_learning"),
    ".paths": ("GridPath", "check"),
    ".reactive": ("FieldConfig", "RolloutConfig", "mslap", "potential_field"),
    ".search": ("SearchConfig", "astar", "dijkstra"),
    ".maps": ("GridPlan", "MapError", "read_map", "read_scen", "write_map", "write_scen"),
    ".online": ("GridScenario", "OnlineConfig", "OnlineFlight", "fly_online"),
    ".risk": ("CellWeights", "RiskConfig", "cell_weights", "dbvf", "inflate", "next_cell_gaussian",
              "next_cell_uniform", "refine"),
})
