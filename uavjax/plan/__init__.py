"""Planners that turn a scenario into controls: the straight baseline, the JAX relaxation
(`relax`) and its closed loop (`closed_loop`), discrete choice + one batched LP solve
(`choice`, on the fixed-choice LP of `fixed`, solved by `interior`), the receding-horizon loop (`horizon`), the Bézier smoother; the conversion to
`verify`'s Problem/Plan; and the pipeline that runs a batch through sim and a planner."""

from .._lazy import exports

__getattr__, __dir__, __all__ = exports(__name__, {
    ".baseline": ("straight",),
    ".choice": ("ChoiceConfig", "Chosen", "plan_batch"),
    ".fixed": ("Choice",),
    ".interior": ("InteriorConfig",),
    ".closed_loop": ("true_boxes",),
    ".convert": ("intruder_boxes", "to_plan", "to_problem"),
    ".horizon": ("Edge", "HorizonConfig", "MadePlan", "Mission", "MissionFlight", "cube_edge", "fly_mission",
                 "fly_missions", "make_plan", "make_plans", "relation", "t_collision"),
    ".pipeline": ("Outcome", "PLANNERS", "eval_chunk", "fly_scenario", "run_batch", "run_one"),
    ".smoothing": ("Smoothed", "smooth"),
})
