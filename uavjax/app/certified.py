"""The certified sample of `uavjax eval`: the relaxation's plans of the first scenarios of
a run, repaired, checked exactly and solved by SCIP cold and warm-started.

Each sampled scenario becomes a bundle file (its `verify.Problem` on the plan grid and the
relaxation's `verify.Plan`), so anyone can re-run `uavjax certify` on it; each result is
one JSON record written as soon as it is known, so an interrupted run keeps what it has.
Only `write_bundles` touches JAX output (numpy copies of it); the certification itself is
numpy and verify.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np

import verify
from verify.solving import DECIDED

from ..records import computed_once


def bundle_paths(folder: Path, tag: str, indices) -> list[Path]:
    return [folder / f"{tag}-scenario-{i:06d}.bundle.json" for i in indices]


def write_bundles(setup, kept, paths: list[Path]) -> None:
    """The first len(paths) scenarios of `kept` = (scenario, flight, planned), numpy with
    a leading batch axis, as bundle files (problem on the plan grid, relaxed plan)."""
    from ..plan.convert import lookahead_steps, to_problem
    from ..plan.relax import take, to_plan

    scenarios, _, planned = kept
    step = setup.planner.step
    until = lookahead_steps(setup.scenario, step, setup.planner.lookahead)
    for i, path in enumerate(paths):
        scenario, one = take(scenarios, i), take(planned, i)
        problem = to_problem(setup, scenario, (one.intruder_centre, one.intruder_half), step, one.known, until)
        verify.save_bundle(path, problem, to_plan(one.plan, one.instance, problem))


def _solve_record(solution: verify.Solution, seconds: float) -> dict:
    return {"status": solution.status, "time_s": seconds, "objective": solution.objective,
            "bound": solution.bound, "nodes": solution.nodes}


def certify_one(problem: verify.Problem, guess: verify.Plan, limits: verify.Limits) -> dict:
    """Exact check of the relaxed plan; its repair (faces fixed, arrival free); SCIP cold,
    then warm-started with the repaired plan (or the relaxation's discrete choices when
    the repair failed); the repaired plan's gap to the best bound either solve proved."""
    raw = verify.check(problem, guess)
    repaired, why = verify.repair(problem, guess, free_arrival=True)
    exact = verify.check(problem, repaired) if repaired is not None else None
    feasible = exact is not None and exact.feasible
    runs = {}
    for name, start, kind in (("cold", None, "full"), ("warm", repaired if feasible else guess,
                                                        "full" if feasible else "discrete")):
        t0 = time.perf_counter()
        solution = verify.solve(verify.build(problem), limits, start=start, start_kind=kind)
        runs[name] = _solve_record(solution, time.perf_counter() - t0)
        if solution.warm_start is not None:
            runs[name]["warm_start_accepted"] = solution.warm_start.accepted
    bounds = [r["bound"] for r in runs.values() if r["bound"] is not None]
    bound = max(bounds) if bounds else None
    cost = float(exact.cost) if feasible else None
    gap = verify.relative_gap(cost, bound)  # None without a feasible plan or a bound
    infeasible = any(r["status"] == "infeasible" for r in runs.values())
    return {
        "vehicles": len(problem.vehicles),
        "boxes": problem.n_boxes,
        "relax_exact_feasible": raw.feasible,
        "relax_violations": len(raw.violations),
        "relax_cost": None if raw.cost is None else float(raw.cost),
        "repaired_feasible": feasible,
        "repair_failure": "" if feasible else (why or f"{len(exact.violations)} violation(s) after repair"),
        "repaired_cost": cost,
        "problem_infeasible": infeasible,
        "bound": bound,
        "gap": gap,
        "cold": runs["cold"],
        "warm": runs["warm"],
    }


def certify_sample(paths: list[Path], limits: verify.Limits, tag: str, progress, resume: bool = True) -> list[dict]:
    """One record per bundle (index order), each computed once and saved beside it;
    `progress(done)` is called after each."""
    records = []
    for n, path in enumerate(paths):
        out = path.with_name(path.name.replace(".bundle.json", f".{tag}.result.json"))

        def compute(path=path):
            problem, guess = verify.load_bundle(path)
            return {"index": int(path.name.split("-scenario-")[1][:6]), "bundle": path.name,
                    **certify_one(problem, guess, limits)}

        records.append(computed_once(out, compute, resume))
        progress(n + 1)
    return records


def summarise(records: list[dict]) -> dict | None:
    """The sample's figures: repaired feasibility, gap, SCIP cold vs warm (JSON-ready)."""
    if not records:
        return None
    med = lambda xs: float(statistics.median(xs)) if xs else None
    ok = [r for r in records if r["repaired_feasible"]]
    both = [r for r in ok if r["cold"]["status"] in DECIDED and r["warm"]["status"] in DECIDED]
    speedups = [r["cold"]["time_s"] / r["warm"]["time_s"] for r in both if r["warm"]["time_s"] > 0]
    return {
        "n": len(records),
        "relax_exact_feasible": sum(r["relax_exact_feasible"] for r in records),
        "repaired_feasible": len(ok),
        "problem_infeasible": sum(r["problem_infeasible"] for r in records),
        "median_gap": med([r["gap"] for r in ok if r["gap"] is not None]),
        "max_gap": max((r["gap"] for r in ok if r["gap"] is not None), default=None),
        "solved_cold": sum(r["cold"]["status"] in DECIDED for r in records),
        "solved_warm": sum(r["warm"]["status"] in DECIDED for r in records),
        "median_cold_s": med([r["cold"]["time_s"] for r in records]),
        "median_warm_s": med([r["warm"]["time_s"] for r in records]),
        "median_speedup": med(speedups),
    }


def rows_by_index(records: list[dict]) -> dict[int, dict]:
    """The per-scenario CSV columns of the sample."""
    out = {}
    for r in records:
        out[r["index"]] = {
            "repaired_feasible": int(r["repaired_feasible"]),
            "repaired_cost": np.nan if r["repaired_cost"] is None else r["repaired_cost"],
            "certified_gap": np.nan if r["gap"] is None else r["gap"],
            "scip_cold_s": r["cold"]["time_s"],
            "scip_warm_s": r["warm"]["time_s"],
        }
    return out
