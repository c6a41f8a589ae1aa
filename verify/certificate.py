"""Certify a plan: exact feasibility, and how far from the optimum it is.

Feasibility is exact (`verify.exact`, rationals, no tolerance). Optimality comes from a
SCIP run warm-started with the plan: its dual bound is a floating-point claim of SCIP's
(within its feasibility tolerance 1e-6), stated as such in the certificate; the VIPR
proofs of `verify.proof` make it exact.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from fractions import Fraction

import pyscipopt

from .exact import Feasibility, check, relative_gap
from .milp import TIGHT, Formulation, build
from .problem import SCHEMA_VERSION, Plan, Problem, plan_to_dict
from .solving import Limits, Solution, repair, solve

VERDICTS = {"certified": 0, "violated": 1, "infeasible": 1, "suboptimal": 1, "undecided": 2}
MAX_LISTED = 200  # violations listed in the JSON; the count is always complete


@dataclass(frozen=True)
class Certificate:
    """The answer for one plan.

    verdict: certified (exactly feasible, gap <= limits.gap) | violated | infeasible (no
    plan exists) | suboptimal (feasible, proven farther than limits.gap from the optimum:
    SCIP proved the optimum, or found an exactly feasible plan cheaper by more than that) |
    undecided (feasible, the limits ran out first); exit_code: 0 / 1 / 1 / 1 / 2.
    feasibility: the exact check of the plan; cost: its exact cost (None if infeasible);
    bound: SCIP's lower bound on the optimum; gap: `relative_gap(cost, bound)`; solution: the
    SCIP run; better: SCIP's better plan, repaired and exactly checked, when it found one.
    """

    verdict: str
    feasibility: Feasibility
    cost: Fraction | None
    bound: float | None
    gap: float | None
    solution: Solution
    limits: Limits
    formulation: Formulation
    better: Plan | None = None
    better_cost: Fraction | None = None
    reason: str = ""

    @property
    def exit_code(self) -> int:
        return VERDICTS[self.verdict]

    def to_dict(self, problem: Problem) -> dict:
        f, s = self.feasibility, self.solution
        return {
            "schema_version": SCHEMA_VERSION,
            "kind": "certificate",
            "verdict": self.verdict,
            "reason": self.reason,
            "feasible": f.feasible,
            "violation_count": len(f.violations),
            "violations": [v.to_dict() for v in f.violations[:MAX_LISTED]],
            "cost": None if self.cost is None else float(self.cost),
            "cost_exact": None if self.cost is None else str(self.cost),
            "arrival_step": list(f.arrival_step),
            "fuel_exact": str(f.fuel),
            "bound": self.bound,
            "bound_kind": "SCIP dual bound (floating point, feasibility tolerance 1e-6)",
            "gap": self.gap,
            "requested_gap": self.limits.gap,
            "tolerances": {
                "feasibility": "exact: rational arithmetic, no tolerance",
                "goal_tolerance_m": [v.goal_tolerance for v in problem.vehicles],
                "formation_tolerance_m": None if problem.formation is None else problem.formation.tolerance,
                "repair_margin_m": self.limits.tighten,
                "state_deviation": f.state_deviation,
            },
            "solver": {
                "name": "SCIP",
                "version": pyscipopt.Model().version(),
                "pyscipopt": pyscipopt.__version__,
                "status": s.status,
                "objective": s.objective,
                "nodes": s.nodes,
                "time_s": s.time_s,
                "runs": s.runs,
                "warm_start": None if s.warm_start is None else dataclasses.asdict(s.warm_start),
                "limits": dataclasses.asdict(self.limits),
                "formulation": dataclasses.asdict(self.formulation),
            },
            "better_plan": None if self.better is None else plan_to_dict(self.better),
            "better_cost": None if self.better_cost is None else float(self.better_cost),
        }

    def summary(self) -> str:
        f = self.feasibility
        lines = [f"verdict: {self.verdict}" + (f" ({self.reason})" if self.reason else "")]
        if f.violations:
            lines.append(f"violations: {len(f.violations)}")
            lines += [f"  {v.describe()}" for v in f.violations[:10]]
            if len(f.violations) > 10:
                lines.append(f"  ... and {len(f.violations) - 10} more")
        if self.cost is not None:
            lines.append(f"cost: {float(self.cost):.6f} (arrival steps {list(f.arrival_step)})")
        if self.bound is not None:
            lines.append(f"bound: {self.bound:.6f}" + (f"  gap: {self.gap:.3e}" if self.gap is not None else ""))
        if self.better_cost is not None:
            lines.append(f"better plan found: cost {float(self.better_cost):.6f}")
        s = self.solution
        lines.append(f"SCIP: {s.status}, {s.nodes} nodes, {s.time_s:.2f} s, {s.runs} run(s)")
        return "\n".join(lines)

    def to_json(self, problem: Problem) -> str:
        return json.dumps(self.to_dict(problem), allow_nan=False, indent=1)


def certify(problem: Problem, plan: Plan, limits: Limits | None = None, formulation: Formulation = TIGHT,
            warm: bool = True) -> Certificate:
    """Exact feasibility of `plan`, then a SCIP run for the bound, warm-started with the
    plan when it is feasible (`warm=False`: cold, as if SCIP had never seen it); limits
    default to `Limits()`."""
    limits = Limits() if limits is None else limits
    feas = check(problem, plan)
    milp = build(problem, formulation)
    start = plan if feas.feasible and warm else None
    solution = solve(milp, limits, start=start)
    if solution.status == "infeasible":
        return Certificate("infeasible", feas, None, None, None, solution, limits, formulation,
                           reason=solution.reason)
    bound = solution.bound
    better = better_cost = None
    if solution.plan is not None and (feas.cost is None or solution.objective < float(feas.cost) - 1e-9):
        repaired, _ = repair(problem, solution.plan, limits.tighten)
        if repaired is not None:
            checked = check(problem, repaired)
            if checked.feasible and (feas.cost is None or checked.cost < feas.cost):
                better, better_cost = repaired, checked.cost
    if not feas.feasible:
        return Certificate("violated", feas, None, bound, None, solution, limits, formulation, better, better_cost,
                           reason=f"{len(feas.violations)} constraint(s) broken")
    cost = feas.cost
    gap = relative_gap(cost, bound)
    # the optimum costs at most what the better plan costs: farther than that is proven too
    behind = relative_gap(cost, better_cost) if better_cost is not None else None
    if gap is not None and gap <= limits.gap + 1e-9:
        verdict, reason = "certified", ""
    elif solution.status == "optimal":
        verdict, reason = "suboptimal", f"proven gap {gap:.3e} > requested {limits.gap:g}"
    elif behind is not None and behind > limits.gap + 1e-9:
        verdict, reason = "suboptimal", (f"a plan {behind:.3e} cheaper exists (the certificate's better plan) > "
                                         f"requested {limits.gap:g}")
    else:
        at = "before proving any bound" if gap is None else f"at gap {gap:.3e}"
        verdict, reason = "undecided", f"SCIP stopped ({solution.status}) {at}"
    return Certificate(verdict, feas, cost, bound, gap, solution, limits, formulation, better, better_cost, reason)
