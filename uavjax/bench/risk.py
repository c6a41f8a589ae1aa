"""P(NMAC) by adaptive importance sampling against Monte Carlo, on the default encounter
family, with the eval's default planner (the closed loop) unless told otherwise.

Both go through `uavjax.studies.importance.run_importance` (the same flights, the same compile):
a Monte Carlo reference of `--reference` scenarios (its own per-sample variance says how
many scenarios Monte Carlo needs for a 95 % interval of ±20 % relative on P(NMAC)), then
`--rounds` cross-entropy rounds of `--per-round` scenarios and `--samples` scenarios of the
fitted proposal, on scenarios of their own. The importance sampler's need is the same
count from its per-sample variance, plus every scenario its rounds flew. Last line:
ratio=<Monte Carlo's need ÷ importance sampling's>, the planner, both estimates, their
needs, agree=1 where the IS estimate lies inside the reference's 95 % interval, and the
scenarios per second.

    python -m uavjax.bench.risk [--reference 16384] [--rounds 3] [--per-round 512]
        [--samples 1024] [--chunk 256] [--planner choice|straight] [--replan 5] [--failure nmac]
"""

from __future__ import annotations

import argparse
import json
import time


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reference", type=int, default=16384, help="Monte Carlo scenarios of the reference")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--per-round", type=int, default=512)
    parser.add_argument("--samples", type=int, default=1024)
    parser.add_argument("--chunk", type=int, default=256)
    parser.add_argument("--planner", choices=("choice", "straight"), default="choice")
    parser.add_argument("--replan", type=float, default=5.0, help="s between the closed loop's re-plans")
    parser.add_argument("--failure", choices=("nmac", "well_clear"), default="nmac")
    args = parser.parse_args(argv)

    import jax
    from rich.progress import Progress

    from uavjax.sim.setup import PlannerConfig, Setup
    from uavjax.sim.tracking import TrackerConfig
    from uavjax.studies import importance as imp

    planner = PlannerConfig(name=args.planner, replan=args.replan if args.planner == "choice" else 0.0)
    setup = Setup(planner=planner, tracking=TrackerConfig(model="imm"))
    key = jax.random.key(0)
    common = dict(failure=args.failure, chunk=args.chunk)
    reference_cfg = imp.ImportanceConfig(rounds=0, samples=args.reference, **common)
    is_cfg = imp.ImportanceConfig(rounds=args.rounds, per_round=args.per_round, samples=args.samples, **common)
    name = f"{args.planner}" + (f" replan={args.replan:g}" if args.planner == "choice" else "")
    print(f"backend={jax.default_backend()} planner={name} failure={args.failure} reference={args.reference} "
          f"rounds={args.rounds}x{args.per_round} samples={args.samples} chunk={args.chunk}")
    t0 = time.perf_counter()
    cylinder = imp.cylinder_of(is_cfg, setup.safety)
    imp.sample.lower(setup, imp.prior(setup.scenario), key, 0, args.chunk, cylinder).compile()
    print(f"compile_s={time.perf_counter() - t0:.0f}")
    timed = {}
    with Progress() as progress:
        for label, rcfg, root in (("reference", reference_cfg, jax.random.key(1)), ("importance", is_cfg, key)):
            total = rcfg.rounds * rcfg.per_round + rcfg.samples
            task = progress.add_task(label, total=total)
            t0 = time.perf_counter()
            timed[label] = imp.run_importance(setup, rcfg, root, advance=lambda n, t=task: progress.advance(t, n))
            timed[label]["wall_s"] = time.perf_counter() - t0
            progress.console.print(f"{label}: {json.dumps(timed[label]['estimate'])}")
    ref, est = timed["reference"]["estimate"], timed["importance"]["estimate"]
    for r in timed["importance"]["rounds"]:
        print(f"round: level={r['level']:.3f} failures={r['failures']} mean={r['mean']} scale={r['scale']}")
    need_mc = imp.needed(ref)
    need_is = imp.needed(est) + timed["importance"]["evaluations"] - est["n"]
    agree = int(ref["low"] <= est["value"] <= ref["high"])
    per_s = (timed["reference"]["evaluations"] + timed["importance"]["evaluations"]) / (
        timed["reference"]["wall_s"] + timed["importance"]["wall_s"])
    print(f"ratio={need_mc / need_is:.2f} planner={name.replace(' ', ':')} p_is={est['value']:.5f} "
          f"p_is_low={est['low']:.5f} p_is_high={est['high']:.5f} p_mc={ref['value']:.5f} p_mc_low={ref['low']:.5f} "
          f"p_mc_high={ref['high']:.5f} need_mc={need_mc:.0f} need_is={need_is:.0f} ess={est['ess']:.0f} "
          f"is_failures={est['failures']} mc_failures={ref['failures']} agree={agree} per_s={per_s:.1f}")


if __name__ == "__main__":
    main()
