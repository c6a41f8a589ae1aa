"""uavjax.verify: the exact side. numpy, fractions and pyscipopt only; never JAX."""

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
    load_plan,
    load_problem,
    plan_from_dict,
    plan_to_dict,
    problem_from_dict,
    problem_to_dict,
    save_plan,
    save_problem,
    write_atomic,
    write_json_atomic,
)

__all__ = [
    "SCHEMA_VERSION", "Box", "ContractError", "Formation", "MovingBox", "Plan", "PopUp", "Problem",
    "Vehicle", "check_plan", "check_problem", "load_plan", "load_problem", "plan_from_dict",
    "plan_to_dict", "problem_from_dict", "problem_to_dict", "save_plan", "save_problem",
    "write_atomic", "write_json_atomic",
]
