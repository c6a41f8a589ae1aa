"""uavjax: batched, differentiable UAV encounter evaluation in JAX.

One scenario at a time in every function, `jax.vmap` at the edges, `lax.scan` over time.
The wings follow the data flow and import downwards only: `sim` (the world) <- `plan`
(planners) <- `grids`, `studies` (the thesis's experiments) <- `app` (CLI, eval job);
docs/architecture.md draws it. The exact verifier is the sibling package `verify` (numpy +
pyscipopt, no JAX). The names below are the public API, loaded on first use.
"""

from ._lazy import exports

__version__ = "0.1.0"

__getattr__, __dir__, __all__ = exports(__name__, {
    ".sim": ("AdsbConfig", "Metrics", "PlannerConfig", "Recording", "RecordingError", "Reports", "SafetyConfig",
             "Scenario", "ScenarioConfig", "Setup", "Track", "TrackerConfig", "Trajectory", "VehicleLimits",
             "axis_models", "discretize", "evaluate", "predict", "read_recording", "rollout", "sample",
             "sample_one", "sample_reports", "track", "track_batch", "well_clear_violation"),
    ".plan": ("Edge", "HorizonConfig", "MadePlan", "Mission", "MissionFlight", "Outcome", "PLANNERS", "Smoothed",
              "cube_edge", "eval_chunk", "fly_mission", "fly_missions", "intruder_boxes", "make_plan", "make_plans",
              "relation", "relax", "run_batch", "run_one", "smooth", "straight", "t_collision", "to_plan",
              "to_problem"),
    ".grids": ("CellWeights", "GridPlan", "GridScenario", "MapError", "OnlineConfig", "OnlineFlight", "RiskConfig",
               "cell_weights", "dbvf", "fly_online", "inflate", "next_cell_gaussian", "next_cell_uniform",
               "read_map", "read_scen", "refine", "write_map", "write_scen"),
    ".studies": ("STUDIES", "Chapter2Config", "Chapter3Config", "Chapter4Config", "FalsifyConfig", "ImportanceConfig",
                 "grid_scenario", "mission", "run_chapter2", "run_chapter3", "run_chapter4", "run_importance"),
    ".app": ("falsify",),
})
