"""Certifying every plan of a batch: serially, on the local process pool and on a local Ray,
and which path gives a certificate sooner: SCIP cold, or warm-started from the relaxation.

The plans are those of an eval batch (the default encounter family and planner=relax, as
`uavjax eval` makes them), written as bundles. Each is certified by the same job
(`uavjax.app.certified.certify_job`: repair, then SCIP at the eval's limits) serially, on
the pool and on Ray; verdicts must agree. Ray's start-up is timed apart (a cluster is
started once, not per batch).

The path comparison, per plan whose encounter both paths solve to the gap: cold = SCIP
cold (all it needs); warm = the plan's share of the eval batch's time (sampling,
tracking, relaxation and flight) + the repair + SCIP warm-started from it.
warm_vs_cold = Σ cold / Σ warm (> 1: the warm path certifies sooner).

Last line: ratio=<pool speed-up over serial> ray_ratio=… certified=k/n undecided=…
failed=… per_plan_s=… warm_vs_cold=…

    python -m uavjax.bench.certify [--plans 64] [--workers 2] [--time-limit 20] [--no-ray]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plans", type=int, default=64)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--time-limit", type=float, default=20.0, help="SCIP per plan (the eval's default)")
    parser.add_argument("--gap", type=float, default=1e-4, help="the eval's default")
    parser.add_argument("--iterations", type=int, default=None, help="relaxation iterations (default: the eval's)")
    parser.add_argument("--no-ray", action="store_true")
    parser.add_argument("--out", help="keep the bundles and results here (default: a temporary folder)")
    args = parser.parse_args(argv)

    import dataclasses

    import jax

    import verify
    from uavjax.app.certified import certify_bundles, result_tag
    from uavjax.app.eval_job import RunFiles, compute_chunks
    from uavjax.app.workers import Backend
    from uavjax.sim.setup import PlannerConfig, Setup
    from verify.solving import DECIDED

    planner = PlannerConfig(name="relax")  # conf/planner/relax.yaml is these defaults
    if args.iterations:
        planner = dataclasses.replace(planner, iterations=args.iterations)
    setup = Setup(planner=planner)
    limits = verify.Limits(time_limit=args.time_limit, gap=args.gap)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or tmp)
        files = RunFiles.of(setup, args.plans, 0, out, args.plans, 0, args.plans)
        t0 = time.perf_counter()
        _, timing = compute_chunks(setup, files, 0, False, lambda n: None)
        eval_s = timing["run_s"] / args.plans
        print(f"backend={jax.default_backend()} plans={args.plans} eval batch: {time.perf_counter() - t0:.1f} s "
              f"(compile {timing['compile_s']:.1f} s), {1e3 * eval_s:.0f} ms per scenario")
        bundles = files.bundles()

        def certify(path, backend):
            tag = result_tag(limits, path) + backend.name  # every backend computes its own
            t0 = time.perf_counter()
            records, _ = certify_bundles(bundles, limits, path, backend, tag)
            wall = time.perf_counter() - t0
            counts = {v: sum(r["verdict"] == v for r in records) for v in dict.fromkeys(r["verdict"] for r in records)}
            print(f"{path:>4} {backend.name:>6} x{1 if backend.name == 'serial' else backend.n_workers}: "
                  f"{wall:6.1f} s  {counts}")
            return records, wall

        serial, serial_s = certify("warm", Backend("serial"))
        pool, pool_s = certify("warm", Backend("pool", args.workers))
        verdicts = [r["verdict"] for r in serial]
        same = [r["verdict"] for r in pool] == verdicts
        ray_ratio = "not_run"
        if not args.no_ray:
            import ray

            t0 = time.perf_counter()
            ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False)
            print(f"ray start-up: {time.perf_counter() - t0:.1f} s (not counted)")
            try:
                on_ray, ray_s = certify("warm", Backend("ray", args.workers))
            finally:
                ray.shutdown()
            same = same and [r["verdict"] for r in on_ray] == verdicts
            ray_ratio = f"{serial_s / ray_s:.2f}"
        cold, _ = certify("cold", Backend("serial"))

    both = [(w, c) for w, c in zip(serial, cold) if "scip_status" in w and "scip_status" in c
            and w["scip_status"] in DECIDED and c["scip_status"] in DECIDED]
    warm_s = sum(eval_s + w["repair_s"] + w["scip_s"] for w, _ in both)
    cold_s = sum(c["scip_s"] for _, c in both)
    print(f"path comparison over {len(both)} plans solved both ways: cold SCIP {cold_s:.1f} s; warm {warm_s:.1f} s "
          f"(eval share {eval_s * len(both):.1f} + repair {sum(w['repair_s'] for w, _ in both):.1f} + SCIP "
          f"{sum(w['scip_s'] for w, _ in both):.1f})")
    print(f"verdicts identical on every backend: {same}")
    if not verdicts:
        raise SystemExit("no plans to certify")
    count = lambda v: sum(x == v for x in verdicts)
    warm_vs_cold = f"{cold_s / warm_s:.2f}" if warm_s > 0 else "nan"
    print(f"ratio={serial_s / pool_s:.2f} ray_ratio={ray_ratio} certified={count('certified')}/{len(verdicts)} "
          f"undecided={count('undecided')} failed={count('failed')} per_plan_s={serial_s / len(verdicts):.2f} "
          f"warm_vs_cold={warm_vs_cold} same_verdicts={same} suboptimal={count('suboptimal')} "
          f"violated={count('violated')} workers={args.workers}")


if __name__ == "__main__":
    main()
