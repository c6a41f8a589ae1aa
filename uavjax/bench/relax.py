"""The batched planner against the exact solver: plans per second of the JAX relaxation
at a batch of `--batch` instances vs SCIP solving the same instances to PROVEN optimality
one at a time, and the quality of the relaxation's plans.

Instances: `verify.instances.crossing(seed)` (3 UAVs, T = 20, 5 boxes, 1 intruder), seeds
0..N-1. SCIP: `verify.solve` (decomposed by vehicle where that is exact) with gap 0, the
wall time of build + solve per instance. Ours: `relax.relax_batch` on the N instances
tiled to the batch, compiled first (compiling is not planning). Quality: each plan
repaired (`verify.repair`, faces fixed, arrival free) and checked exactly; the gap of the
feasible ones to the proven optimum. evals_per_instance: loss-and-gradient evaluations
(iterations × restarts × arrival candidates); kernel_gflops: those evaluations' FLOPs
(XLA's count for one) per second.
Last line: ratio=<ours plans/s ÷ SCIP plans/s> feasible_frac=… median_gap=… relax_per_s=…
scip_per_s=… evals_per_instance=… kernel_gflops=…

    python -m uavjax.bench.relax [--instances 16] [--batch 1024] [--iterations N] [--restarts N]
                                 [--offsets 0 1 2 3 5 8]
"""

from __future__ import annotations

import argparse
import statistics
import time


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=16)
    parser.add_argument("--vehicles", type=int, default=3)
    parser.add_argument("--batch", type=int, default=1024, help="batch size of the throughput run")
    parser.add_argument("--iterations", type=int, help="the relaxation's Adam steps (default: its own)")
    parser.add_argument("--restarts", type=int, help="the relaxation's restarts (default: its own)")
    parser.add_argument("--offsets", type=int, nargs="+", help="arrival candidates after the earliest (default: its own)")
    args = parser.parse_args(argv)

    import jax
    import numpy as np

    import verify
    from uavjax.plan import relax
    from verify.instances import crossing

    problems = [crossing(seed, n_vehicles=args.vehicles) for seed in range(args.instances)]
    tuning = {"iterations": args.iterations, "restarts": args.restarts,
              "arrival_offsets": None if args.offsets is None else tuple(args.offsets)}
    cfg = relax.config_for(problems[0], **{k: v for k, v in tuning.items() if v is not None})
    instances = relax.stack([relax.from_problem(p) for p in problems])
    key = jax.random.key(0)

    scip_s, optima = 0.0, []
    for i, p in enumerate(problems):
        t = time.perf_counter()
        sol = verify.solve(verify.build(p), verify.Limits(time_limit=600.0, gap=0.0))
        scip_s += time.perf_counter() - t
        if sol.status != "optimal":
            raise SystemExit(f"instance {i}: SCIP did not prove optimality ({sol.status} {sol.reason})")
        optima.append(sol.objective)
        print(f"instance={i} optimum={sol.objective:.4f} scip_s={time.perf_counter() - t:.2f}", flush=True)

    out = jax.block_until_ready(relax.relax_batch(cfg, instances, key))
    feasible, gaps = 0, []
    for i, p in enumerate(problems):
        guess = relax.to_plan(relax.take(out, i), relax.take(instances, i), p)
        plan, why = verify.repair(p, guess, free_arrival=True)
        exact = verify.check(p, plan) if plan is not None else None
        if exact is not None and exact.feasible:
            feasible += 1
            gaps.append((float(exact.cost) - optima[i]) / optima[i])
        print(f"instance={i} relax_violation={float(out.violation[i]):.3g} "
              f"repaired={'feasible' if exact is not None and exact.feasible else why or 'violated'} "
              f"gap={f'{gaps[-1]:.4f}' if exact is not None and exact.feasible else '-'}", flush=True)

    reps = -(-args.batch // args.instances)
    big = jax.tree_util.tree_map(lambda a: np.concatenate([a] * reps)[: args.batch], instances)
    compiled = relax.relax_batch.lower(cfg, big, key).compile()
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(big, jax.random.key(1)))
    relax_per_s = args.batch / (time.perf_counter() - t0)
    evals = cfg.iterations * cfg.restarts * len(cfg.arrival_offsets)
    scip_per_s = args.instances / scip_s
    print(f"ratio={relax_per_s / scip_per_s:.1f} feasible_frac={feasible / len(problems):.2f} "
          f"median_gap={statistics.median(gaps) if gaps else float('nan'):.4f} relax_per_s={relax_per_s:.1f} "
          f"scip_per_s={scip_per_s:.2f} evals_per_instance={evals} "
          f"kernel_gflops={relax_per_s * evals * _flops_per_eval(cfg, relax.take(instances, 0)) / 1e9:.2f} "
          f"backend={jax.default_backend()} batch={args.batch}")


def _flops_per_eval(cfg, inst) -> float:
    """XLA's FLOP count of one loss-and-gradient evaluation of the relaxation."""
    import jax
    import jax.numpy as jnp

    from uavjax.plan import relax

    inst = jax.tree_util.tree_map(jnp.asarray, inst)
    w = jnp.zeros((inst.start.shape[0], cfg.horizon, cfg.dim), jnp.float32)
    arrive = jnp.full(inst.start.shape[0], cfg.horizon // 2, jnp.int32)
    grad = jax.jit(jax.grad(lambda w: relax._loss(cfg, inst, w, arrive, 1.0, 1.0)))
    analysis = grad.lower(w).compile().cost_analysis()
    analysis = analysis[0] if isinstance(analysis, list) else analysis
    return float(analysis.get("flops", 0.0))


if __name__ == "__main__":
    main()
