"""Warm-start and solve a plan's MILP with SCIP; repair a float solution into an exact one.

Solving decomposes by vehicle when it can: dropping the constraints that couple vehicles
(separation) is a relaxation, so the sum of the vehicles' own optima is a lower bound on
the coupled optimum, and when their combined plan keeps every separation it IS the coupled
optimum. Only when it does not is the coupled model solved (SCIP does not split the
vehicles by itself: about 6x slower on the reference family). With a formation, the
vehicles are solved together.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np
from pyscipopt import SCIP_PARAMSETTING, quicksum

from .constraints import arrival_steps
from .exact import relative_gap, simulate
from .milp import TIGHT, Milp, build, plan_values, solution_plan
from .problem import Plan, Problem, check_plan, restrict, restrict_plan

DECIDED = ("optimal", "gap_limit")
_STATUS = {"optimal": "optimal", "infeasible": "infeasible", "timelimit": "time_limit", "nodelimit": "node_limit",
           "totalnodelimit": "node_limit", "gaplimit": "gap_limit", "userinterrupt": "interrupted",
           "inforunbd": "infeasible", "unbounded": "unbounded"}


@dataclass(frozen=True)
class Limits:
    """How long and how far to solve.

    time_limit s (the whole solve); node_limit: branch-and-bound nodes per SCIP run (None:
    no limit); gap: relative gap (cost - bound) / cost at which a solve stops and a plan
    counts as optimal; threads: SCIP's concurrent solvers (1: one); decompose: solve the
    vehicles one by one when that is exact (module docstring); settings: "fast" (SCIP with
    its cutting-plane separators off: 3.4x faster here) or "default" (SCIP's defaults);
    tighten: δ m of the repair (`repair`); verbose: show SCIP's log (its progress).
    """

    time_limit: float = 60.0
    node_limit: int | None = None
    gap: float = 1e-4
    threads: int = 1
    decompose: bool = True
    settings: str = "fast"
    tighten: float = 1e-3
    verbose: bool = False

    def __post_init__(self):
        def bad(name, reason):
            raise ValueError(f"Limits.{name}: {reason}")

        if not (self.time_limit > 0 and math.isfinite(self.time_limit)):
            bad("time_limit", f"must be a finite number > 0, got {self.time_limit!r}")
        if self.node_limit is not None and self.node_limit < 1:
            bad("node_limit", f"must be >= 1, got {self.node_limit!r}")
        if not 0 <= self.gap < 1:
            bad("gap", f"must lie in [0, 1), got {self.gap!r}")
        if self.threads < 1:
            bad("threads", f"must be >= 1, got {self.threads!r}")
        if self.settings not in ("fast", "default"):
            bad("settings", f"must be 'fast' or 'default', got {self.settings!r}")
        if not self.tighten > 0:
            bad("tighten", f"must be > 0, got {self.tighten!r}")


@dataclass(frozen=True)
class WarmStart:
    """What became of a warm start. kind: "full" | "controls" | "discrete";
    accepted: SCIP took it (None for partial starts: SCIP completes them while solving);
    reason: the first constraint it broke when it was refused."""

    kind: str
    accepted: bool | None
    reason: str = ""


@dataclass(frozen=True)
class Solution:
    """The result of `solve`. status: optimal | gap_limit | time_limit | node_limit |
    infeasible | interrupted; objective: the best plan's cost (SCIP's float value), bound:
    the proven lower bound, gap: (objective - bound) / |objective|; nodes: over every SCIP
    run; time_s: wall time of the whole solve; scip_s: SCIP's own solving time, summed over
    its runs (time_s less building models in Python and loading the start); runs: how many;
    plan: the best plan (floats, not yet exact: see `repair`); reason: why, when infeasible."""

    status: str
    objective: float | None
    bound: float | None
    gap: float | None
    nodes: int
    time_s: float
    runs: int
    plan: Plan | None
    warm_start: WarmStart | None = None
    reason: str = ""
    scip_s: float = 0.0

    @property
    def decided(self) -> bool:
        return self.status in DECIDED or self.status == "infeasible"


def warm_start(milp: Milp, plan: Plan, kind: str = "full") -> WarmStart:
    """Give SCIP `plan` as a starting solution before `optimize()`.

    kind "full": every variable (states, controls, and the discrete choices the plan's
    geometry implies); "controls": the controls only, "discrete": the binaries only — both
    as SCIP partial solutions, which SCIP completes by a sub-MIP while solving.
    """
    if kind not in ("full", "controls", "discrete"):
        raise ValueError(f"warm_start kind: must be 'full', 'controls' or 'discrete', got {kind!r}")
    check_plan(plan, milp.problem)
    s = milp.scip
    values = plan_values(milp, plan, controls=kind != "discrete", discrete=kind != "controls")
    if kind == "full":
        sol = s.createSol()
        for var, x in values:
            s.setSolVal(sol, var, x)
        if not s.checkSol(sol, printreason=False, completely=True, original=True):
            return WarmStart(kind, False, _first_broken(milp, values))
        s.addSol(sol, free=True)
        return WarmStart(kind, True)
    # SCIP drops a partial solution with more than this share unknown, without a word
    s.setParam("heuristics/completesol/maxunknownrate", 1.0)
    sol = s.createPartialSol()
    for var, x in values:
        s.setSolVal(sol, var, x)
    s.addSol(sol, free=True)
    return WarmStart(kind, None)


def _first_broken(milp: Milp, values: dict) -> str:
    """The name and excess of the first row the values break, by SCIP's tolerance."""
    s = milp.scip
    by_name = {v.name: x for v, x in values}
    for var in s.getVars():
        x = by_name.get(var.name, 0.0)
        if x < var.getLbOriginal() - 1e-6 or x > var.getUbOriginal() + 1e-6:
            return f"bound of {var.name}: {x:.9g} outside [{var.getLbOriginal():.9g}, {var.getUbOriginal():.9g}]"
    for cons in s.getConss():
        activity = sum(a * by_name.get(name, 0.0) for name, a in s.getValsLinear(cons).items())
        lhs, rhs = s.getLhs(cons), s.getRhs(cons)
        tol = 1e-6 * max(1.0, abs(activity))
        if activity > rhs + tol or activity < lhs - tol:
            return f"row {cons.name}: activity {activity:.9g} outside [{lhs:.9g}, {rhs:.9g}]"
    return "refused by SCIP (no single row found broken)"


def _arrival_cut(milp: Milp, plan: Plan) -> None:
    """A feasible start bounds the arrival of every better plan: its cost Σ a + ε F has
    ε F < 1 (ε is chosen so), so a cheaper plan arrives in no more steps in total — for
    one vehicle, by the start's arrival step. Valid for the optimum, and it cuts away every
    branch of later arrivals, which SCIP's objective cutoff alone does not."""
    p = milp.problem
    T = p.horizon
    arrival = arrival_steps(p, plan.states) if plan.arrival_step is None else np.asarray(plan.arrival_step)
    fuel = p.fuel_weight * float(np.abs(plan.controls).sum())
    if fuel >= 1 or np.any(arrival < 0) or milp.arrival:
        return
    if len(p.vehicles) == 1:
        r = milp.reached[0][int(arrival[0])]
        if not isinstance(r, int):
            milp.scip.chgVarLb(r, 1.0)
        return
    steps = [1 - r for row in milp.reached for r in row[:T]]
    milp.scip.addCons(quicksum(steps) <= int(arrival.sum()), name="incumbent_arrival")


def _run(milp: Milp, limits: Limits, time_left: float, start: Plan | None, start_kind: str) -> Solution:
    """One SCIP run of `milp`."""
    if milp.infeasible:
        return Solution("infeasible", None, None, None, 0, 0.0, 0, None, reason=milp.infeasible)
    s = milp.scip
    s.hideOutput(quiet=not limits.verbose)
    s.setParam("limits/time", max(time_left, 0.01))
    s.setParam("limits/gap", limits.gap)
    if limits.node_limit is not None:
        s.setParam("limits/nodes", limits.node_limit)
    if limits.settings == "fast":
        s.setSeparating(SCIP_PARAMSETTING.OFF)
    ws = warm_start(milp, start, start_kind) if start is not None else None
    if ws is not None and ws.accepted:
        _arrival_cut(milp, start)
    if limits.threads > 1:
        s.setParam("parallel/maxnthreads", limits.threads)
        s.solveConcurrent()
    else:
        s.optimize()
    status = _STATUS.get(s.getStatus(), s.getStatus())
    plan, objective = None, None
    if s.getNSols() > 0 and status != "infeasible":
        best = s.getBestSol()
        plan = solution_plan(milp, lambda v: s.getSolVal(best, v))
        objective = s.getSolObjVal(best)
    bound = s.getDualbound() if status != "infeasible" else None
    if bound is not None and abs(bound) >= s.infinity():
        bound = None  # stopped before the root LP: no bound yet
    reason = "SCIP proved that no plan meets every constraint" if status == "infeasible" else ""
    return Solution(status, objective, bound, relative_gap(objective, bound), s.getNNodes(), s.getSolvingTime(), 1,
                    plan, ws, reason, s.getSolvingTime())


def solve(milp: Milp, limits: Limits | None = None, start: Plan | None = None, start_kind: str = "full") -> Solution:
    """Solve `milp` within `limits` (default `Limits()`), warm-started from `start` when given
    (`warm_start`'s kinds). SCIP keeps its state in `milp.scip`: build again to solve again."""
    limits = Limits() if limits is None else limits
    t0 = time.perf_counter()
    p = milp.problem

    def left():
        return limits.time_limit - (time.perf_counter() - t0)

    if not (limits.decompose and len(p.vehicles) > 1 and p.formation is None and not milp.infeasible):
        sol = _run(milp, limits, left(), start, start_kind)
        return dataclasses.replace(sol, time_s=time.perf_counter() - t0)
    parts = []
    for c in range(len(p.vehicles)):
        sub = build(restrict(p, [c]), milp.formulation)
        sol = _run(sub, limits, left(), None if start is None else restrict_plan(start, [c]), start_kind)
        if sol.status == "infeasible":
            reason = sol.reason.replace("vehicles[0]", f"vehicles[{c}]")
            return dataclasses.replace(sol, reason=reason, time_s=time.perf_counter() - t0, runs=len(parts) + 1,
                                       scip_s=sol.scip_s + sum(s.scip_s for s in parts))
        parts.append(sol)
        if sol.status not in DECIDED:
            break
    nodes, scip_s = sum(s.nodes for s in parts), sum(s.scip_s for s in parts)
    complete = len(parts) == len(p.vehicles) and all(s.bound is not None for s in parts)
    bound = sum(s.bound for s in parts) if complete else None
    ws = parts[0].warm_start
    if len(parts) == len(p.vehicles) and all(s.status in DECIDED for s in parts):
        plan = Plan(*(np.concatenate([getattr(s.plan, k) for s in parts]) for k in Plan.__dataclass_fields__))
        if _separated(p, plan):
            objective = sum(s.objective for s in parts)
            status = "optimal" if all(s.status == "optimal" for s in parts) else "gap_limit"
            return Solution(status, objective, bound, relative_gap(objective, bound), nodes,
                            time.perf_counter() - t0, len(parts), plan, ws, scip_s=scip_s)
    if left() <= 0:
        return Solution("time_limit", None, bound, None, nodes, time.perf_counter() - t0, len(parts), None, ws,
                        scip_s=scip_s)
    # the vehicles' own optima conflict (or ran out of time): solve them together
    full = _run(milp, limits, left(), start, start_kind)
    if bound is not None and full.bound is not None and bound > full.bound:
        full = dataclasses.replace(full, bound=bound, gap=relative_gap(full.objective, bound))
    return dataclasses.replace(full, nodes=full.nodes + nodes, time_s=time.perf_counter() - t0,
                               runs=full.runs + len(parts), scip_s=full.scip_s + scip_s)


def _separated(problem: Problem, plan: Plan) -> bool:
    """Every pair keeps the separation minimum at steps 1..T (up to SCIP's tolerance)."""
    pos = plan.states[:, 1:, : problem.dim]
    for i in range(len(pos)):
        for j in range(i + 1, len(pos)):
            if np.any(np.abs(pos[i] - pos[j]).max(axis=-1) < problem.vehicle_separation - 1e-6):
                return False
    return True


def repair(problem: Problem, plan: Plan, tighten: float = 1e-3, free_arrival: bool = False) -> tuple[Plan | None, str]:
    """An exactly feasible plan with the same discrete choices as `plan`, or None and why.

    A float solution breaks exact checks by rounding (1e-15 past a bound). With its
    discrete choices fixed (one face per disjunction: the plan's `active_face` where it
    names one, else the one with the most room; the arrival step; the visits), the
    remaining LP is solved with every safety inequality tightened by δ = `tighten` m, and
    the plan re-derived from the LP's controls; the exact check of the result is up to
    the caller (`verify.exact.check`). With `free_arrival` the arrival binaries stay
    free: a small MILP that also finds the earliest arrival those choices allow (for
    heuristic plans whose timing is only roughly right).
    """
    check_plan(plan, problem)
    milp = build(problem, dataclasses.replace(TIGHT, tighten=tighten))
    if milp.infeasible:
        return None, milp.infeasible
    s = milp.scip
    arrival_vars = {v.name for row in milp.reached for v in row if not isinstance(v, int)}
    # a minimum-speed face is left free where the plan picks it: its covering row forces it
    # only before the arrival, and a fixed 1 would hold the speed after it too
    speed_vars = {z.name for zs in milp.min_speed.values() for _, z in zs}
    for var, x in plan_values(milp, plan, controls=False, pick_one=True):
        if free_arrival and var.name in arrival_vars or var.name in speed_vars and round(x) == 1:
            continue
        s.fixVar(var, round(x))
    s.setParam("limits/time", 30.0)
    s.setSeparating(SCIP_PARAMSETTING.OFF)
    s.optimize()
    if s.getNSols() == 0:
        return None, f"the plan's discrete choices admit no plan with a {tighten:g} m margin ({s.getStatus()})"
    best = s.getBestSol()
    repaired = solution_plan(milp, lambda v: s.getSolVal(best, v))
    states = simulate(problem, repaired.controls).astype(float)
    return Plan(states, repaired.controls, repaired.arrival_step, repaired.active_face), ""


def write_model(milp: Milp, path: str) -> None:
    """Write the MILP for any solver; the format follows the extension (.mps, .lp, .cip)."""
    if milp.infeasible:
        raise ValueError(f"write_model: no model to write, {milp.infeasible}")
    milp.scip.writeProblem(str(path), trans=False, verbose=False)


__all__ = ["DECIDED", "Limits", "Solution", "WarmStart", "repair", "solve", "warm_start", "write_model"]
