"""Falsification: the gradient search against Monte Carlo sampling of the same family,
each for the same wall-clock budget, against the closed-loop `planner=relax`.

Both run through `uavjax.app.falsify_job.search` (the code `uavjax falsify` runs): chains
start at the family's scenarios 0, 1, 2, ... of seed 0; Monte Carlo evaluates each once,
the gradient search takes up to `--iterations` steps on each. A failure is a confirmed
NMAC (the ordinary pipeline's), each in a different context scenario. Compile time is
reported, not counted in the budget. Last line: ratio=<gradient failures per minute ÷
Monte Carlo's>, the counts, the highest log-prior among each side's failures (that of the
intruder in the closest approach), the budget, each side's failures per evaluation and the
ceiling: the ratio were every evaluation of the gradient search a failure (its evaluations
per minute ÷ Monte Carlo's failures per minute). Failures are distinct encounters, so one
evaluation finds at most one: no search that confirms each candidate with the planner in
the loop beats Monte Carlo by more than that.

    python -m uavjax.bench.falsify [--budget 120] [--starts 32] [--iterations 3]
        [--step polyak|adam] [--learning-rate R] [--aim-steps 3] [--likelihood-weight 0]
        [--gradient frozen|full] [--replan 5] [--lookahead 30] [--no-monte-carlo]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=float, default=120.0, help="s of search for each side (compile excluded)")
    parser.add_argument("--starts", type=int, default=32, help="chains at once")
    parser.add_argument("--iterations", type=int, default=3, help="evaluations per chain")
    parser.add_argument("--step", choices=("polyak", "adam"), default="polyak")
    parser.add_argument("--learning-rate", type=float, default=None, help="default: the step's own")
    parser.add_argument("--aim-steps", type=int, default=3)
    parser.add_argument("--no-monte-carlo", action="store_true", help="the gradient search only")
    parser.add_argument("--likelihood-weight", type=float, default=0.0)
    parser.add_argument("--gradient", choices=("frozen", "full"), default="frozen")
    parser.add_argument("--replan", type=float, default=5.0, help="s between re-plans (0: the open loop)")
    parser.add_argument("--lookahead", type=float, default=30.0, help="s")
    args = parser.parse_args(argv)

    import jax
    import numpy as np

    from uavjax.app.falsify_job import search
    from uavjax.sim.setup import PlannerConfig, Setup
    from uavjax.studies.falsify import FalsifyConfig

    setup = Setup(planner=PlannerConfig(name="relax", replan=args.replan, lookahead=args.lookahead))
    lr = {} if args.learning_rate is None else {"learning_rate": args.learning_rate}
    if args.step == "adam" and not lr:
        lr = {"learning_rate": 0.5}
    fcfg = FalsifyConfig(starts=args.starts, iterations=args.iterations, step=args.step, aim_steps=args.aim_steps,
                         likelihood_weight=args.likelihood_weight, gradient=args.gradient, budget_s=args.budget, **lr)
    print(f"backend={jax.default_backend()} budget_s={args.budget} starts={args.starts} iterations={args.iterations} "
          f"step={fcfg.step} learning_rate={fcfg.learning_rate} aim_steps={fcfg.aim_steps} likelihood_weight={args.likelihood_weight} gradient={args.gradient} "
          f"replan={args.replan} lookahead={args.lookahead}")
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for method in ("gradient",) if args.no_monte_carlo else ("gradient", "monte_carlo"):
            res = search(setup, fcfg, method, 0, Path(tmp) / method, resume=False)
            found = res["failures"]
            n = len(found.get("index", ()))
            per_min = n / (res["elapsed_s"] / 60)
            best = float(np.max(found["log_prior"])) if n else float("nan")
            out[method] = (n, per_min, best, res["evaluations"] / (res["elapsed_s"] / 60), n / res["evaluations"])
            print(f"{method}: failures={n} per_min={per_min:.2f} evaluations={res['evaluations']} "
                  f"rounds={res['rounds']} elapsed_s={res['elapsed_s']:.1f} compile_s={res['compile_s']:.1f} "
                  f"closest={min(res['history']['closest']):.4f} best_logprior={best:.2f}")
    if args.no_monte_carlo:
        return
    (n_g, rate_g, best_g, evals_g, yield_g), (n_mc, rate_mc, best_mc, _, yield_mc) = out["gradient"], out["monte_carlo"]
    ratio = rate_g / rate_mc if rate_mc > 0 else float("inf")
    ceiling = evals_g / rate_mc if rate_mc > 0 else float("inf")
    print(f"ratio={ratio:.3f} failures={n_g} mc_failures={n_mc} best_logprior={best_g:.2f} "
          f"mc_best_logprior={best_mc:.2f} budget_s={args.budget:g} per_eval={yield_g:.4f} mc_per_eval={yield_mc:.4f} "
          f"ceiling={ceiling:.2f}")


if __name__ == "__main__":
    main()
