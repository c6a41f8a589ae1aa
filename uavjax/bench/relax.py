"""The batched planner against the exact solver: plans per second of the JAX planner at a
batch of `--batch` instances vs SCIP solving the same instances to PROVEN optimality one at
a time, and the quality of the planner's plans.

Instances: `verify.instances.crossing(seed)` (3 UAVs, T = 20, 5 boxes, 1 intruder), seeds
0..N-1. SCIP: `verify.solve` (decomposed by vehicle where that is exact) with gap 0, the
wall time of build + solve per instance. Ours, `--planner`:
- `choice` (default): discrete choices read off paths improved by rounds of batched
  interior-point LP solves (`uavjax.plan.choice`); its plans are scored exactly as they
  come out;
- `relax`: the smooth relaxation (`uavjax.plan.relax`), whose plans are scored after
  `verify.repair` (faces fixed, arrival free, in SCIP), and the repair's time (per plan,
  one at a time) is added to the batch's.
Throughput: the N instances tiled to the batch (every copy planned anew), compiled first
(compiling is not planning; the quality pass is the same compiled batch's first N), timed
once before SCIP's run and once after it, the mean (this machine's speed drifts by a
third over minutes: both sides are measured over the same stretch).
Quality: each of the N plans checked exactly (`verify.check`); feasible_frac: the share
that is feasible; median_gap: of those, the gap to the proven optimum.
Last line: ratio=<ours plans/s ÷ SCIP plans/s> feasible_frac=… median_gap=… plans_per_s=…
scip_per_s=… instances=… candidates=<LPs per instance> lp_iterations=<Newton steps per LP, mean>
lp_agree=<share of plans whose own feasibility flag the exact check confirms> planner=…

    python -m uavjax.bench.relax [--instances 48] [--batch 1024] [--planner choice|relax]
"""

from __future__ import annotations

import argparse
import statistics
import time


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=48)
    parser.add_argument("--vehicles", type=int, default=3)
    parser.add_argument("--batch", type=int, default=1024, help="batch size of the throughput run")
    parser.add_argument("--planner", choices=("choice", "relax"), default="choice")
    parser.add_argument("--iterations", type=int, help="Newton steps of a cold LP (choice) or Adam steps (relax)")
    args = parser.parse_args(argv)

    import jax
    import numpy as np

    import verify
    from uavjax.plan import choice, interior, relax
    from verify.instances import crossing

    problems = [crossing(seed, n_vehicles=args.vehicles) for seed in range(args.instances)]
    cfg = relax.config_for(problems[0], **({"iterations": args.iterations}
                                           if args.planner == "relax" and args.iterations else {}))
    plan_cfg = choice.ChoiceConfig()
    if args.planner == "choice" and args.iterations:
        plan_cfg = choice.ChoiceConfig(solver=interior.InteriorConfig(iterations=args.iterations))
    instances = relax.stack([relax.from_problem(p) for p in problems])
    key = jax.random.key(0)

    if args.planner == "choice":
        run = lambda batch, k: choice.plan_batch(cfg, plan_cfg, batch, k)
    else:
        run = lambda batch, k: relax.relax_batch(cfg, batch, k)
    reps = -(-args.batch // args.instances)
    big = jax.tree_util.tree_map(lambda a: np.concatenate([a] * reps)[: args.batch], instances)
    compiled = jax.jit(run).lower(big, key).compile()  # once: the quality pass is the batch's first copy

    def planned_s(k):  # one timed batch
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(big, jax.random.key(k)))
        return time.perf_counter() - t0

    # ours timed before and after SCIP's run: this machine's speed drifts over minutes
    planned = [planned_s(1)]
    scip_s, optima = 0.0, []
    for i, p in enumerate(problems):
        t = time.perf_counter()
        sol = verify.solve(verify.build(p), verify.Limits(time_limit=600.0, gap=0.0))
        scip_s += time.perf_counter() - t
        if sol.status != "optimal":
            raise SystemExit(f"instance {i}: SCIP did not prove optimality ({sol.status} {sol.reason})")
        optima.append(sol.objective)
        print(f"instance={i} optimum={sol.objective:.4f} scip_s={time.perf_counter() - t:.2f}", flush=True)

    planned.append(planned_s(2))
    if args.batch >= args.instances:
        out = jax.tree_util.tree_map(lambda a: a[: args.instances], compiled(big, key))
    else:
        out = jax.block_until_ready(run(instances, key))
    feasible, agree, gaps, repair_s = 0, 0, [], 0.0
    for i, p in enumerate(problems):
        if args.planner == "choice":
            one = relax.take(out.plan, i)
            plan, claimed = verify.Plan(np.asarray(one.states, float), np.asarray(one.controls, float)), bool(out.feasible[i])
        else:
            t = time.perf_counter()
            plan, _ = verify.repair(p, relax.to_plan(relax.take(out, i), relax.take(instances, i), p), free_arrival=True)
            repair_s += time.perf_counter() - t
            claimed = plan is not None
        exact = verify.check(p, plan) if plan is not None else None
        ok = exact is not None and exact.feasible
        feasible += ok
        agree += ok == claimed
        if ok:
            gaps.append((float(exact.cost) - optima[i]) / optima[i])
        print(f"instance={i} feasible={ok} claimed={claimed} gap={f'{gaps[-1]:.4f}' if ok else '-'}", flush=True)

    elapsed = sum(planned) / len(planned) + repair_s * args.batch / args.instances  # relax: every plan repaired
    plans_per_s = args.batch / elapsed
    scip_per_s = args.instances / scip_s
    if args.planner == "choice":  # Newton steps per LP, on average: cold starts and warm rounds
        candidates = int(out.candidates[0])
        iterations = round(plan_cfg.newton_steps / candidates, 1)
    else:
        candidates, iterations = cfg.restarts * len(cfg.arrival_offsets), cfg.iterations
    print(f"ratio={plans_per_s / scip_per_s:.1f} feasible_frac={feasible / len(problems):.2f} "
          f"median_gap={statistics.median(gaps) if gaps else float('nan'):.4f} plans_per_s={plans_per_s:.1f} "
          f"scip_per_s={scip_per_s:.2f} instances={len(problems)} candidates={candidates} lp_iterations={iterations} "
          f"lp_agree={agree / len(problems):.2f} planner={args.planner} backend={jax.default_backend()} "
          f"batch={args.batch}")


if __name__ == "__main__":
    main()
