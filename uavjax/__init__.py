"""uavjax: batched, differentiable UAV encounter evaluation in JAX.

One scenario at a time in every function, `jax.vmap` at the edges, `lax.scan` over time.
The exact verifier lives in the sibling package `verify` (numpy + pyscipopt, no JAX).
"""

from .adsb import AdsbConfig, Recording, RecordingError, Reports, read_recording, sample_reports
from .convert import intruder_boxes, to_plan, to_problem
from .dynamics import VehicleLimits, discretize, rollout
from .evaluate import Metrics, SafetyConfig, evaluate, well_clear_violation
from .pipeline import Outcome, Setup, eval_chunk, run_batch, run_one
from .planners import PLANNERS, Trajectory, straight
from .scenario import Scenario, ScenarioConfig, sample, sample_one
from .tracking import Track, TrackerConfig, axis_models, predict, track, track_batch

__version__ = "0.1.0"

__all__ = [
    "AdsbConfig", "Recording", "RecordingError", "Reports", "read_recording", "sample_reports",
    "intruder_boxes", "to_plan", "to_problem", "VehicleLimits", "discretize", "rollout", "Metrics",
    "SafetyConfig", "evaluate", "well_clear_violation", "Outcome", "Setup", "eval_chunk", "run_batch",
    "run_one", "PLANNERS", "Trajectory", "straight", "Scenario", "ScenarioConfig", "sample",
    "sample_one", "Track", "TrackerConfig", "axis_models", "predict", "track", "track_batch",
]
