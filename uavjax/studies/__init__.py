"""The thesis's experiments, one module each (chapter 2: the planner comparison; chapter 3:
formations and the finite horizon; chapter 4: the online grid planner): missions, study
loops, tables and their figures; and falsification (`falsify`: the search for the
encounters that break a planner; `importance`: how likely a failure is)."""

from .._lazy import exports

__getattr__, __dir__, __all__ = exports(__name__, {
    ".chapter2": ("Chapter2Config", "run_chapter2"),
    ".chapter3": ("Chapter3Config", "mission", "run_chapter3"),
    ".chapter4": ("Chapter4Config", "grid_scenario", "run_chapter4"),
    ".falsify": ("FalsifyConfig",),
    ".importance": ("ImportanceConfig", "run_importance"),
    ".registry": ("STUDIES", "Study"),
})
