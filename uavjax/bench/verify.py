"""The verifier: time to PROVEN optimality, ours vs the thesis's plain formulation.

Instances: `verify.instances.crossing(seed)` — 3 UAVs, T = 20, 2-D, 5 static boxes,
1 intruder, H = 16 — seeds 0..4. Every solve runs to gap 0 (SCIP's own optimality).
- ours cold: `verify.solve(verify.build(p))` (tight formulation, per-vehicle
  decomposition, separators off); ours warm: the same, warm-started with the optimal plan
  after `verify.repair`;
- plain: M = 1000 everywhere, one arrival binary per step, no cuts, no decomposition,
  SCIP's defaults, cold.
Both must reach the same optimum (checked), and the repaired plan must pass the exact
check. `--variants` adds rows that switch single changes on or off (the ablation).
Last line: ratio=<plain / ours cold, medians> cold_median_s=… warm_median_s=… plain_median_s=…

    python -m uavjax.bench.verify [--seeds 5] [--vehicles 3] [--plain-limit 600] [--variants]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import verify
from verify.instances import crossing

VARIANTS = {
    # name: (formulation, limits) — each switches one thing relative to ours or plain
    "plain+decompose": (verify.PLAIN, dict(settings="default", decompose=True)),
    "tight, coupled, SCIP defaults": (verify.TIGHT, dict(settings="default", decompose=False)),
    "tight, coupled, separators off": (verify.TIGHT, dict(settings="fast", decompose=False)),
    "tight, decomposed, SCIP defaults": (verify.TIGHT, dict(settings="default", decompose=True)),
    "tight without cuts, decomposed, separators off": (dataclasses.replace(verify.TIGHT, cuts=False),
                                                       dict(settings="fast", decompose=True)),
    "tight without arrival-first branching, decomposed, separators off": (
        dataclasses.replace(verify.TIGHT, arrival_first=False), dict(settings="fast", decompose=True)),
}


def timed(problem, formulation, limits, start=None):
    t0 = time.perf_counter()
    sol = verify.solve(verify.build(problem, formulation), limits, start=start)
    return sol, time.perf_counter() - t0


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--vehicles", type=int, default=3)
    parser.add_argument("--plain-limit", type=float, default=600.0, help="s per plain solve")
    parser.add_argument("--variants", action="store_true", help="also time the ablation variants")
    args = parser.parse_args(argv)

    ours = verify.Limits(time_limit=600.0, gap=0.0)
    plain = verify.Limits(time_limit=args.plain_limit, gap=0.0, settings="default", decompose=False)
    cold, warm, ref, timeouts, worst_violations = [], [], [], 0, 0
    extra = {name: [] for name in VARIANTS} if args.variants else {}
    for seed in range(args.seeds):
        p = crossing(seed, n_vehicles=args.vehicles)
        sol, t_cold = timed(p, verify.TIGHT, ours)
        plan, why = verify.repair(p, sol.plan)
        if plan is None:
            raise SystemExit(f"seed {seed}: repair failed: {why}")
        exact = verify.check(p, plan)
        worst_violations = max(worst_violations, len(exact.violations))
        sol_w, t_warm = timed(p, verify.TIGHT, ours, start=plan)
        sol_p, t_plain = timed(p, verify.PLAIN, plain)
        timeouts += sol_p.status != "optimal"
        if sol_p.status == "optimal" and abs(sol_p.objective - sol.objective) > 1e-6 * abs(sol.objective):
            raise SystemExit(f"seed {seed}: optima differ: ours {sol.objective!r}, plain {sol_p.objective!r}")
        cold.append(t_cold)
        warm.append(t_warm)
        ref.append(t_plain)
        print(f"seed={seed} optimum={sol.objective:.6f} arrival={list(exact.arrival_step)} runs={sol.runs} "
              f"cold_s={t_cold:.2f} warm_s={t_warm:.2f} warm_start={sol_w.warm_start.accepted} "
              f"plain_s={t_plain:.2f} plain_status={sol_p.status} exact_violations={len(exact.violations)}",
              flush=True)
        for name, (formulation, kw) in VARIANTS.items() if args.variants else ():
            sol_v, t_v = timed(p, formulation, verify.Limits(time_limit=args.plain_limit, gap=0.0, **kw))
            extra[name].append(t_v)
            print(f"  variant={name!r} s={t_v:.2f} status={sol_v.status}", flush=True)
    for name, times in extra.items():
        print(f"variant={name!r} median_s={statistics.median(times):.2f}")
    c, w, r = (statistics.median(x) for x in (cold, warm, ref))
    print(f"ratio={r / c:.2f} cold_median_s={c:.2f} warm_median_s={w:.2f} plain_median_s={r:.2f} "
          f"plain_timeouts={timeouts} exact_violations={worst_violations}")


if __name__ == "__main__":
    main()
