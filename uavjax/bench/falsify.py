"""Falsification: the gradient search and the cross-entropy method against Monte Carlo
sampling of the same family, each for the same wall-clock budget, against the default
planner (planner=choice, the closed loop re-planning every 5 s, the IMM tracker).

All three run through `uavjax.app.falsify_job.search` (the code `uavjax falsify` runs):
chains start at the family's scenarios 0, 1, 2, ... of seed 0; Monte Carlo evaluates each
once, the gradient search takes up to `--iterations` steps on each, the cross-entropy
method evaluates each once with its intruders' geometry drawn from a proposal refit every
round. A failure is a confirmed NMAC (the ordinary pipeline's), each in a different context
scenario. Compile time is reported, not counted in the budget; the budget counts the
evaluations, the chains' starts and the refits. Last line: ratio=<the best method's
failures per minute ÷ Monte Carlo's>, each method's ratio and counts, the best method's
failures per evaluation (per_eval), Monte Carlo's, and the ceiling: the ratio were every
evaluation of the best method a failure (its evaluations per minute ÷ Monte Carlo's
failures per minute). Failures are distinct encounters, so one evaluation finds at most
one: no search that confirms each candidate with the planner in the loop beats Monte Carlo
by more than that.

    python -m uavjax.bench.falsify [--budget 300] [--starts 32] [--methods gradient,cem]
        [--iterations 3] [--aim-steps 3] [--elite 0.1] [--aimed] [--replan 5] [--lookahead 30]

--aimed starts the searched methods' candidates with every intruder aimed at its target
(`falsify.aimed`); Monte Carlo samples the family as it is either way.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=float, default=300.0, help="s of search for each method (compile excluded)")
    parser.add_argument("--starts", type=int, default=32, help="chains at once")
    parser.add_argument("--methods", default="gradient,cem", help="searches beside Monte Carlo: gradient, cem")
    parser.add_argument("--iterations", type=int, default=3, help="evaluations per gradient chain")
    parser.add_argument("--aim-steps", type=int, default=3)
    parser.add_argument("--elite", type=float, default=0.1, help="the cross-entropy method's elite share")
    parser.add_argument("--aimed", action="store_true", help="the searched methods' candidates start aimed (falsify.aimed)")
    parser.add_argument("--replan", type=float, default=5.0, help="s between re-plans (0: the open loop)")
    parser.add_argument("--lookahead", type=float, default=30.0, help="s")
    args = parser.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    if not methods or not set(methods) <= {"gradient", "cem"}:
        parser.error(f"--methods: some of gradient, cem, got {args.methods!r}")

    import jax

    from uavjax.app.falsify_job import search
    from uavjax.sim.setup import PlannerConfig, Setup
    from uavjax.sim.tracking import TrackerConfig
    from uavjax.studies.falsify import FalsifyConfig

    setup = Setup(planner=PlannerConfig(name="choice", replan=args.replan, lookahead=args.lookahead),
                  tracking=TrackerConfig(model="imm"))
    fcfg = FalsifyConfig(starts=args.starts, iterations=args.iterations, aim_steps=args.aim_steps, elite=args.elite,
                         budget_s=args.budget, aimed=args.aimed)
    print(f"backend={jax.default_backend()} planner=choice replan={args.replan:g} lookahead={args.lookahead:g} "
          f"budget_s={args.budget:g} starts={args.starts} iterations={args.iterations} aim_steps={args.aim_steps} "
          f"elite={args.elite} aimed={int(args.aimed)}")
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for method in methods + ["monte_carlo"]:
            res = search(setup, fcfg, method, 0, Path(tmp) / method, resume=False)
            n = len(res["failures"].get("index", ()))
            minutes = res["elapsed_s"] / 60
            out[method] = {"failures": n, "per_min": n / minutes, "evals_per_min": res["evaluations"] / minutes,
                           "per_eval": n / res["evaluations"]}
            print(f"{method}: failures={n} per_min={n / minutes:.2f} evaluations={res['evaluations']} "
                  f"rounds={res['rounds']} elapsed_s={res['elapsed_s']:.1f} compile_s={res['compile_s']:.1f} "
                  f"closest={min(res['history']['closest']):.4f}")
    mc = out.pop("monte_carlo")
    ratio = {m: r["per_min"] / mc["per_min"] if mc["per_min"] > 0 else float("inf") for m, r in out.items()}
    best = max(ratio, key=ratio.get)
    ceiling = out[best]["evals_per_min"] / mc["per_min"] if mc["per_min"] > 0 else float("inf")
    print(f"ratio={ratio[best]:.3f} best={best} " + " ".join(f"{m}_ratio={r:.3f}" for m, r in ratio.items()) + " "
          + " ".join(f"{m}_failures={r['failures']}" for m, r in out.items())
          + f" mc_failures={mc['failures']} budget_s={args.budget:g} per_eval={out[best]['per_eval']:.4f} "
          f"mc_per_eval={mc['per_eval']:.4f} ceiling={ceiling:.2f} aimed={int(args.aimed)}")


if __name__ == "__main__":
    main()
