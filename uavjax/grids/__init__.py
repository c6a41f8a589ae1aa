"""Grids: Moving AI maps and one huge grid planned with scipy (`maps`), the DBVF and the
Bayesian risk weights in JAX (`risk`), and the online grid planner of thesis Alg. 11."""

from .._lazy import exports

__getattr__, __dir__, __all__ = exports(__name__, {
    ".maps": ("GridPlan", "MapError", "read_map", "read_scen", "write_map", "write_scen"),
    ".online": ("GridScenario", "OnlineConfig", "OnlineFlight", "fly_online"),
    ".risk": ("CellWeights", "RiskConfig", "cell_weights", "dbvf", "inflate", "next_cell_gaussian",
              "next_cell_uniform", "refine"),
})
