"""The relaxation as a warm start for the exact verifier.

Instances: `verify.instances.crossing(seed)` (3 UAVs, T = 20, 5 boxes, 1 intruder),
seeds 0..N-1. The relaxation (`uavjax.plan.relax`, float32, all instances in one vmap) plans
them; `verify.repair` turns each plan into an exactly feasible one (faces fixed, arrival
left to a small MILP) and the exact check decides feasibility. Then, per instance, the
time to PROVEN optimality (gap 0) cold and warm-started with the repaired plan, and the
repaired plan's gap to that optimum. Times: SCIP's own solving time (`Solution.scip_s`,
what `ratio` compares) and the wall time of build + solve (`wall_ratio`). The ceiling:
the same warm solve started from the proven optimum itself (the best any warm start can
do). Throughput: the relaxation at a batch of `--batch` instances (the N tiled), after
compilation.
Last line: ratio=<median cold/warm SCIP time> feasible_frac=… median_gap=… relax_per_s=…
wall_ratio=… ceiling=<median cold/warm from the optimum> repair_s=<median>

    python -m uavjax.bench.warmstart [--instances 20] [--batch 1024] [--iterations N] [--restarts N]
"""

from __future__ import annotations

import argparse
import statistics
import time


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=20)
    parser.add_argument("--vehicles", type=int, default=3)
    parser.add_argument("--batch", type=int, default=1024, help="batch size of the throughput run")
    parser.add_argument("--iterations", type=int, help="the relaxation's Adam steps (default: its own)")
    parser.add_argument("--restarts", type=int, help="the relaxation's restarts (default: its own)")
    args = parser.parse_args(argv)

    import jax
    import numpy as np

    import verify
    from uavjax.plan import relax
    from verify.instances import crossing

    problems = [crossing(seed, n_vehicles=args.vehicles) for seed in range(args.instances)]
    tuning = {k: getattr(args, k) for k in ("iterations", "restarts") if getattr(args, k) is not None}
    cfg = relax.config_for(problems[0], **tuning)
    instances = relax.stack([relax.from_problem(p) for p in problems])
    key = jax.random.key(0)
    t0 = time.perf_counter()
    out = jax.block_until_ready(relax.relax_batch(cfg, instances, key))
    print(f"relax: {args.instances} instances in {time.perf_counter() - t0:.1f} s (with compilation)", flush=True)

    limits = verify.Limits(time_limit=600.0, gap=0.0)

    def timed(p, start=None, kind="full"):
        t = time.perf_counter()
        sol = verify.solve(verify.build(p), limits, start=start, start_kind=kind)
        return sol, time.perf_counter() - t

    speedups, walls, ceilings, repairs, gaps, feasible = [], [], [], [], [], 0
    for i, p in enumerate(problems):
        one, guess = relax.take(out, i), relax.to_plan(relax.take(out, i), relax.take(instances, i), p)
        t = time.perf_counter()
        plan, why = verify.repair(p, guess, free_arrival=True)
        repairs.append(time.perf_counter() - t)
        exact = verify.check(p, plan) if plan is not None else None
        ok = exact is not None and exact.feasible
        feasible += ok
        cold, t_cold = timed(p)
        # no exact plan: give SCIP the relaxation's discrete choices as a partial start
        warm, t_warm = timed(p, plan, "full") if ok else timed(p, guess, "discrete")
        best, _ = verify.repair(p, cold.plan, tighten=1e-5)
        ideal = timed(p, best)[0] if best is not None and verify.check(p, best).feasible else None
        for name, sol in (("warm", warm), ("ceiling", ideal)):
            if sol is not None and abs(sol.objective - cold.objective) > 1e-6 * abs(cold.objective):
                raise SystemExit(f"instance {i}: {name} and cold optima differ: {sol.objective!r} vs {cold.objective!r}")
        gap = (float(exact.cost) - cold.objective) / cold.objective if ok else None
        if gap is not None:
            gaps.append(gap)
        speedups.append(cold.scip_s / warm.scip_s)
        walls.append(t_cold / t_warm)
        if ideal is not None:
            ceilings.append(cold.scip_s / ideal.scip_s)
        print(f"instance={i} relax_cost={float(one.cost):.3f} relax_violation={float(one.violation):.3g} "
              f"repaired={'feasible' if ok else why or 'violated'} gap={'-' if gap is None else f'{gap:.4f}'} "
              f"optimum={cold.objective:.4f} repair_s={repairs[-1]:.2f} cold_scip_s={cold.scip_s:.2f} "
              f"warm_scip_s={warm.scip_s:.2f} optimum_start_scip_s={ideal.scip_s if ideal else float('nan'):.2f} "
              f"cold_wall_s={t_cold:.2f} warm_wall_s={t_warm:.2f} "
              f"warm_start={warm.warm_start.accepted if warm.warm_start else None}", flush=True)

    reps = -(-args.batch // args.instances)
    big = jax.tree_util.tree_map(lambda a: np.concatenate([a] * reps)[: args.batch], instances)
    compiled = relax.relax_batch.lower(cfg, big, key).compile()  # this shape, not timed
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(big, jax.random.key(1)))
    per_s = args.batch / (time.perf_counter() - t0)
    med = statistics.median
    print(f"ratio={med(speedups):.2f} feasible_frac={feasible / len(problems):.2f} "
          f"median_gap={med(gaps) if gaps else float('nan'):.4f} relax_per_s={per_s:.1f} wall_ratio={med(walls):.2f} "
          f"ceiling={med(ceilings) if ceilings else float('nan'):.2f} repair_s={med(repairs):.2f} "
          f"backend={jax.default_backend()} batch={args.batch}")


if __name__ == "__main__":
    main()
