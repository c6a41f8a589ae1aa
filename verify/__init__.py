"""uavjax.verify: the exact side. numpy, fractions and pyscipopt only; never JAX.

Problem/Plan (the contract) -> `model` (the MILP as plain rows) -> `build` (in SCIP) ->
`solve` (warm-started, decomposed by vehicle when exact) -> `repair` (float solution to
exact plan) -> `certify` (exact feasibility in rationals, gap from SCIP's bound) ->
Certificate; `prove` writes a VIPR proof of the bound that `check_proof` re-checks in
rationals without any solver.
"""

import importlib

# Loaded on first use (PEP 562): the solver-free parts (`check`, `check_proof`, the JSON
# contract) never import pyscipopt, so a proof can be re-checked where no solver exists.
_EXPORTS = {
    "certificate": ("VERDICTS", "Certificate", "certify"),
    "constraints": ("arrival_steps",),
    "exact": ("Feasibility", "Violation", "check", "relative_gap", "simulate"),
    "milp": ("PLAIN", "TIGHT", "Formulation", "Milp", "build", "model", "reach"),
    "problem": ("SCHEMA_VERSION", "Box", "ContractError", "Formation", "MovingBox", "Plan", "PopUp", "Problem",
                "Vehicle", "check_plan", "check_problem", "load_bundle", "load_plan", "load_problem", "plan_from_dict",
                "plan_to_dict", "problem_from_dict", "problem_to_dict", "restrict", "restrict_plan", "save_bundle",
                "save_plan", "save_problem", "validate", "write_atomic", "write_json_atomic"),
    "proof": ("Proof", "ProofLimits", "prove"),
    "proofcheck": ("ProofCheck", "check_proof"),
    "solving": ("Limits", "Solution", "WarmStart", "repair", "solve", "warm_start", "write_model"),
    "vipr": ("ViprError",),
}
# No module is named like a function it exports (solving.solve, certificate.certify):
# importing a submodule binds its name on the package, which would hide the function.
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = sorted(_MODULE_OF)


def __getattr__(name):
    if name in _MODULE_OF:
        return getattr(importlib.import_module(f".{_MODULE_OF[name]}", __name__), name)
    raise AttributeError(f"module 'verify' has no attribute {name!r}")


def __dir__():
    return __all__
