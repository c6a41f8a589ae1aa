"""uavjax.verify: the exact side. numpy, fractions and pyscipopt only; never JAX.

Problem/Plan (the contract) -> `build` (the MILP in SCIP) -> `solve` (warm-started,
decomposed by vehicle when exact) -> `repair` (float solution to exact plan) ->
`certify` (exact feasibility in rationals, gap from SCIP's bound) -> Certificate.
"""

from .certify import VERDICTS, Certificate, certify
from .exact import Feasibility, Violation, check, simulate
from .milp import PLAIN, TIGHT, Formulation, Milp, build, reach
from .problem import (
    SCHEMA_VERSION,
    Box,
    ContractError,
    Formation,
    MovingBox,
    Plan,
    PopUp,
    Problem,
    Vehicle,
    check_plan,
    check_problem,
    load_bundle,
    load_plan,
    load_problem,
    plan_from_dict,
    plan_to_dict,
    problem_from_dict,
    problem_to_dict,
    save_bundle,
    save_plan,
    save_problem,
    validate,
    write_atomic,
    write_json_atomic,
)
from .solve import Limits, Solution, WarmStart, repair, solve, warm_start, write_model

__all__ = [
    "PLAIN", "SCHEMA_VERSION", "TIGHT", "VERDICTS", "Box", "Certificate", "ContractError", "Feasibility", "Formation",
    "Formulation", "Limits", "Milp", "MovingBox", "Plan", "PopUp", "Problem", "Solution", "Vehicle", "Violation",
    "WarmStart", "build", "certify", "check", "check_plan", "check_problem", "load_bundle", "load_plan",
    "load_problem", "plan_from_dict", "plan_to_dict", "problem_from_dict", "problem_to_dict", "reach", "repair",
    "save_bundle", "save_plan", "save_problem", "simulate", "solve", "validate", "warm_start", "write_atomic",
    "write_json_atomic", "write_model",
]
