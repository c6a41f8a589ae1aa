"""Certify the plans of `uavjax eval` (and of `uavjax certify-batch`): one job per plan.

Each plan to certify is a bundle file (its `verify.Problem` on the plan grid and the
planner's `verify.Plan`), so anyone can re-run `uavjax certify` on it. A job repairs a
plan that fails the exact check into an exactly feasible one (a plan that passes is
certified as it came) and certifies it with SCIP (`verify.certify`),
warm-started from it (path "warm") or cold ("cold"); it writes its record beside the
bundle, atomically, as soon as it is known, so an interrupted run keeps what it has and
a rerun does no plan twice. Jobs run serially, on a local process pool or on Ray
(`workers`). Only `write_bundles` touches JAX output (numpy copies of it); the rest is
numpy and verify, so workers never import JAX.
"""

from __future__ import annotations

import json
import statistics
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import verify
from verify.solving import DECIDED

from ..records import fingerprint
from .workers import Backend, run_jobs

PATHS = ("warm", "cold")
OUTCOMES = ("certified", "suboptimal", "violated", "infeasible", "undecided", "failed")  # failed: no record


def bundle_paths(folder: Path, tag: str, indices) -> list[Path]:
    return [folder / f"{tag}-scenario-{i:06d}.bundle.json" for i in indices]


def write_bundles(setup, kept, paths: list[Path]) -> None:
    """The first len(paths) scenarios of `kept` = (scenario, flight, planned), numpy with
    a leading batch axis, as bundle files (problem on the plan grid, relaxed plan)."""
    from ..plan.convert import to_problem
    from ..plan.instance import take, to_plan

    scenarios, _, planned = kept
    step = setup.planner.step
    for i, path in enumerate(paths):
        scenario, one = take(scenarios, i), take(planned, i)
        problem = to_problem(setup, scenario, (one.intruder_centre, one.intruder_half), step, one.known,
                             int(one.until))
        verify.save_bundle(path, problem, to_plan(one.plan, one.instance, problem))


def certify_plan(problem: verify.Problem, guess: verify.Plan, limits: verify.Limits, path: str = "warm") -> dict:
    """The certificate of a heuristic plan as a JSON-ready record: its exact check; where
    that fails, its repair (discrete choices kept, arrival free); `verify.certify` of the
    plan (repaired where it was), SCIP warm-started from it or cold (`path`). A plan that
    passes the check is certified as it came, so its gap is its own. verdict is the
    certificate's; `best_gap` is the gap of the best plan either side found (the heuristic's
    or SCIP's), so `best_gap <= limits.gap` means the ENCOUNTER is solved, whatever the heuristic did."""
    if path not in PATHS:
        raise ValueError(f"path: must be one of {PATHS}, got {path!r}")
    t0 = time.perf_counter()
    raw = verify.check(problem, guess)
    repaired, why = (guess, "") if raw.feasible else verify.repair(problem, guess, free_arrival=True)
    repair_s = time.perf_counter() - t0
    cert = verify.certify(problem, repaired if repaired is not None else guess, limits, warm=path == "warm")
    cost = None if cert.cost is None else float(cert.cost)
    costs = [c for c in (cost, None if cert.better_cost is None else float(cert.better_cost)) if c is not None]
    s = cert.solution
    return {
        "verdict": cert.verdict,
        "reason": f"repair failed: {why}" if repaired is None else cert.reason,
        "path": path,
        "vehicles": len(problem.vehicles),
        "boxes": problem.n_boxes,
        "relax_exact_feasible": raw.feasible,
        "relax_violations": len(raw.violations),
        "repaired": not raw.feasible,
        "relax_cost": None if raw.cost is None else float(raw.cost),
        "repaired_feasible": repaired is not None and cert.feasibility.feasible,
        "repaired_cost": cost,
        "bound": cert.bound,
        "gap": cert.gap,
        "better_cost": None if cert.better_cost is None else float(cert.better_cost),
        "best_gap": verify.relative_gap(min(costs), cert.bound) if costs else None,
        "scip_status": s.status,
        "nodes": s.nodes,
        "warm_start_accepted": None if s.warm_start is None else s.warm_start.accepted,
        "repair_s": repair_s,
        "scip_s": s.time_s,
        "time_s": time.perf_counter() - t0,
    }


@dataclass(frozen=True)
class Job:
    """One plan to certify: its bundle, where its record goes, how."""

    bundle: Path
    result: Path
    limits: verify.Limits
    path: str


def scenario_index(bundle: Path) -> int | None:
    """The eval scenario a bundle holds (None for a bundle not written by `eval`)."""
    head, sep, tail = bundle.name.partition("-scenario-")
    return int(tail[:6]) if sep and tail[:6].isdigit() else None


def certify_job(job: Job) -> dict:
    """Certify one bundle and write its record (runs in a worker: module level, numpy and
    verify only). A bad bundle raises `verify.ContractError`, which names the field."""
    problem, guess = verify.load_bundle(job.bundle)
    record = {"index": scenario_index(job.bundle), "bundle": job.bundle.name,
              **certify_plan(problem, guess, job.limits, job.path)}
    verify.write_json_atomic(job.result, record)
    return record


def result_tag(limits: verify.Limits, path: str) -> str:
    """Names the result files of these limits and this path: `eval` and `certify-batch`
    with the same ones share their results, a rerun with others redoes them."""
    return fingerprint(limits, path)


def result_path(bundle: Path, tag: str) -> Path:
    name = bundle.name.removesuffix(".json").removesuffix(".bundle")
    return bundle.with_name(f"{name}.{tag}.result.json")


def certify_bundles(bundles: list[Path], limits: verify.Limits, path: str, backend: Backend, tag: str,
                    progress=lambda counts: None, resume: bool = True) -> tuple[list[dict], dict]:
    """One record per bundle (bundle order): read when its result file exists (`resume`),
    else computed by a job on `backend`. A job that failed (bad bundle, worker died twice)
    gives a record with verdict "failed" and the reason, and no file, so a rerun tries it
    again. `progress(counts)` (verdict -> number) after each plan. Returns (records, run):
    run = the limits, how many were reused, computed and failed, the wall time of the jobs."""
    records: list[dict | None] = [None] * len(bundles)
    jobs, where = [], []
    for i, bundle in enumerate(bundles):
        result = result_path(bundle, tag)
        if resume and result.exists():
            records[i] = json.loads(result.read_text())
        else:
            jobs.append(Job(bundle, result, limits, path))
            where.append(i)
    counts = Counter(r["verdict"] for r in records if r is not None)
    progress(counts)
    computed = Counter()

    def done(outcome):
        i = where[outcome.index]
        computed[outcome.ok] += 1
        if outcome.ok:
            records[i] = outcome.value
        else:
            records[i] = {"index": scenario_index(bundles[i]), "bundle": bundles[i].name, "verdict": "failed",
                          "reason": outcome.error, "attempts": outcome.attempts}
        counts[records[i]["verdict"]] += 1
        progress(counts)

    t0 = time.perf_counter()
    if jobs:
        run_jobs(certify_job, jobs, backend, done)
    run = {"gap": limits.gap, "time_limit_s": limits.time_limit, "reused": len(bundles) - len(jobs), "computed": computed[True], "failed": computed[False],
           "wall_s": time.perf_counter() - t0, "backend": backend.name,
           "workers": 1 if backend.name == "serial" else backend.n_workers}
    return records, run


def counts_line(counts) -> str:
    return " ".join(f"{name} {counts[name]}" for name in OUTCOMES if counts[name] or name in ("certified", "violated",
                                                                                               "undecided"))


def summarise(records: list[dict], run: dict | None = None) -> dict | None:
    """The figures of a certified batch (JSON-ready): verdicts, feasibility of the
    repaired plans, gaps, times."""
    if not records:
        return None
    med = lambda xs: float(statistics.median(xs)) if xs else None
    done = [r for r in records if r["verdict"] != "failed"]
    ok = [r for r in done if r["repaired_feasible"]]
    gaps = [r["gap"] for r in ok if r["gap"] is not None]
    counts = Counter(r["verdict"] for r in records)
    return {
        "n": len(records),
        "path": done[0]["path"] if done else None,
        "verdicts": {name: counts[name] for name in OUTCOMES},
        "certified_fraction": counts["certified"] / len(records),
        "failed": [{"bundle": r["bundle"], "reason": r["reason"]} for r in records if r["verdict"] == "failed"],
        "relax_exact_feasible": sum(r["relax_exact_feasible"] for r in done),
        "repaired_feasible": len(ok),
        "problem_infeasible": counts["infeasible"],
        "encounters_solved": sum(r["scip_status"] in DECIDED for r in done),
        "median_gap": med(gaps),
        "max_gap": max(gaps, default=None),
        "median_time_s": med([r["time_s"] for r in done]),
        "total_time_s": sum(r["time_s"] for r in done),
        **({"run": run} if run else {}),
    }


def rows_by_index(records: list[dict]) -> dict[int, dict]:
    """The per-scenario CSV columns of the certified plans."""
    out = {}
    for r in records:
        if r["index"] is None:
            continue
        failed = r["verdict"] == "failed"
        out[r["index"]] = {
            "certificate": r["verdict"],
            "repaired_feasible": np.nan if failed else int(r["repaired_feasible"]),
            "repaired_cost": np.nan if failed or r["repaired_cost"] is None else r["repaired_cost"],
            "certified_gap": np.nan if failed or r["gap"] is None else r["gap"],
            "certify_s": np.nan if failed else r["time_s"],
        }
    return out
