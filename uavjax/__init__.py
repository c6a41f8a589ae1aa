"""uavjax: batched, differentiable UAV encounter evaluation in JAX.

One scenario at a time in every function, `jax.vmap` at the edges, `lax.scan` over time.
The exact verifier lives in the sibling package `verify` (numpy + pyscipopt, no JAX).
"""

import importlib

# Loaded on first use (PEP 562), so `uavjax certify` and `uavjax validate`, which need
# only `verify`, do not pay JAX's start-up.
_EXPORTS = {
    "adsb": ("AdsbConfig", "Recording", "RecordingError", "Reports", "read_recording", "sample_reports"),
    "bayes_grid": ("GridScenario", "OnlineConfig", "StudyConfig", "chapter4", "fly", "run_study"),
    "convert": ("intruder_boxes", "to_plan", "to_problem"),
    "dynamics": ("VehicleLimits", "discretize", "rollout"),
    "evaluate": ("Metrics", "SafetyConfig", "evaluate", "well_clear_violation"),
    "horizon": ("Edge", "Flight", "HorizonConfig", "Mission", "cube_edge", "fly_batch", "make_plan", "make_plans",
                "relation", "t_collision"),
    "grid": ("GridPlan", "MapError", "read_map", "read_scen", "write_map", "write_scen"),
    "pipeline": ("Outcome", "PLANNERS", "Setup", "eval_chunk", "run_batch", "run_one"),
    "planners": ("PlannerConfig", "Trajectory", "straight"),
    "risk": ("CellWeights", "RiskConfig", "cell_weights", "dbvf", "inflate", "next_cell_gaussian", "next_cell_uniform",
             "refine"),
    "smooth": ("Smoothed", "smooth"),
    "scenario": ("Scenario", "ScenarioConfig", "sample", "sample_one"),
    "tracking": ("Track", "TrackerConfig", "axis_models", "predict", "track", "track_batch"),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}

__version__ = "0.1.0"
__all__ = sorted(_MODULE_OF)


def __getattr__(name):
    if name in _MODULE_OF:
        return getattr(importlib.import_module(f".{_MODULE_OF[name]}", __name__), name)
    raise AttributeError(f"module 'uavjax' has no attribute {name!r}")


def __dir__():
    return __all__
