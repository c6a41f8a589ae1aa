"""Closed loop vs open loop vs straight vs the oracle, on the same encounters.

The default encounter family, the same seed and scenarios for every planner, run through
the batched pipeline exactly as `uavjax eval` runs it (chunks of `--chunk`): `straight`
(no avoidance), the planner (`--planner`, default `choice`, the eval's) open loop (one
plan at step 0), the planner closed loop (re-planned every `--replan` s from the current
tracks) and the oracle: the same closed loop with the true intruder paths, its look-ahead
the whole horizon (`setup.oracle_of`; for relax, `planner=oracle`); the tracker is the
eval's (`--tracking imm`). Per planner: scenarios
with an NMAC, UAV-box incursions (static boxes and pop-ups once revealed, of the UAV-box
pairs; pop-ups revealed inside the UAV's braking distance, `Metrics.popup_warning`, count
apart as late pop-ups), UAVs arrived, scenarios and re-plans per second. Last line:
ratio=<straight NMAC rate / closed-loop NMAC rate> and the figures; avoidable: the
scenarios with a closed-loop NMAC that the oracle avoided.

    python -m uavjax.bench.closed_loop [--n 4096] [--chunk 256] [--planner choice] [--lookahead 30]
        [--prediction-growth 0]
        [--intruder-box 75] [--intruder-box-vertical 30.48] [--replan 5] [--replan-iterations 50]
        [--replan-restarts 3] [--tracking imm] [--turn-window 10]
"""

from __future__ import annotations

import argparse
import dataclasses
import time


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=4096, help="scenarios per planner")
    parser.add_argument("--chunk", type=int, default=256)
    parser.add_argument("--planner", choices=("choice", "relax"), default="choice")
    parser.add_argument("--lookahead", type=float, default=None, help="s (default: the planner's)")
    parser.add_argument("--prediction-growth", type=float, default=None, help="s: the predicted boxes' 2σ holds beyond")
    parser.add_argument("--intruder-box", type=float, default=None, help="m (default: safety's)")
    parser.add_argument("--intruder-box-vertical", type=float, default=None, help="m (default: safety's)")
    parser.add_argument("--replan", type=float, default=5.0, help="s between re-plans of the closed loop")
    parser.add_argument("--replan-iterations", type=int, default=None, help="relax's")
    parser.add_argument("--replan-restarts", type=int, default=None, help="relax's")
    parser.add_argument("--tracking", choices=("imm", "cv"), default="imm", help="the tracker (default: the eval's)")
    parser.add_argument("--turn-window", type=float, default=None, help="s: the CV tracker's turn window")
    args = parser.parse_args(argv)

    import jax
    import numpy as np
    from rich.progress import Progress

    from uavjax.plan.pipeline import eval_chunk
    from uavjax.sim.safety import SafetyConfig
    from uavjax.sim.scenario import ScenarioConfig
    from uavjax.sim.setup import PlannerConfig, Setup, oracle_of
    from uavjax.sim.tracking import TrackerConfig

    tuning = {k: v for k, v in (("lookahead", args.lookahead), ("prediction_growth", args.prediction_growth),
                                ("replan_iterations", args.replan_iterations),
                                ("replan_restarts", args.replan_restarts)) if v is not None}
    boxes = {k: v for k, v in (("intruder_box", args.intruder_box), ("intruder_box_vertical", args.intruder_box_vertical))
             if v is not None}
    safety = SafetyConfig(**boxes)
    family = ScenarioConfig()
    closed = PlannerConfig(name=args.planner, replan=args.replan, **tuning)
    planners = {
        "straight": PlannerConfig(name="straight"),
        "open": PlannerConfig(name=args.planner, **tuning),
        "closed": closed,
        # fixed, not the closed loop's: a shorter look-ahead cannot weaken the floor
        "oracle": dataclasses.replace(oracle_of(closed, family.dt), lookahead=family.horizon * family.dt),
    }
    window = {} if args.turn_window is None else {"turn_window": args.turn_window}
    tracking = TrackerConfig(model=args.tracking, **window)
    key, chunk = jax.random.key(0), min(args.chunk, args.n)
    print(f"backend={jax.default_backend()} planner={args.planner} n={args.n} chunk={chunk} intruder_box={safety.intruder_half(3)} "
          f"tuning={tuning} replan={args.replan} tracking={tracking.model} turn_window={tracking.turn_window}")
    rates, nmac = {}, {}
    with Progress() as progress:
        for name, planner in planners.items():
            setup = Setup(scenario=family, planner=planner, safety=safety, tracking=tracking)
            compiled = eval_chunk.lower(setup, key, 0, chunk, 0).compile()
            task = progress.add_task(name, total=args.n)
            parts = []
            t0 = time.perf_counter()
            for start in range(0, args.n, chunk):
                parts.append(jax.device_get(compiled(key, start)[:3]))
                progress.advance(task, chunk)
            run_s = time.perf_counter() - t0
            metrics, sizes, plans = (jax.tree_util.tree_map(lambda *a: np.concatenate(a), *p) for p in zip(*parts))
            nmac[name] = metrics.nmac > 0
            late = (metrics.popup_distance < 0) & (metrics.popup_warning < 0)
            inside = np.concatenate([metrics.box_distance, np.where(late, np.inf, metrics.popup_distance)], -1)
            n_pairs = max(np.sum(np.isfinite(metrics.box_distance)) + np.sum(np.isfinite(metrics.popup_distance)), 1)
            rates[name] = {
                "nmac": float(np.mean(metrics.nmac > 0)),
                "box_incursions": float(np.sum(inside < 0) / n_pairs),
                "late_popups": float(np.sum(late) / n_pairs),
                "arrived": float(np.sum(metrics.reached_goal_step >= 0) / np.sum(sizes["uavs"])),
                "per_s": args.n / run_s,
                "replans_per_s": float(np.sum(plans.get("replans", 0))) / run_s,
            }
            r = rates[name]
            progress.console.print(f"{name}: NMAC in {r['nmac']:.2%} of scenarios, box incursions "
                                   f"{r['box_incursions']:.2%} of UAV-box pairs (late pop-ups {r['late_popups']:.2%}), "
                                   f"arrived {r['arrived']:.2%}, {r['per_s']:.1f} scenarios/s, "
                                   f"{r['replans_per_s']:.0f} re-plans/s")
    closed = rates["closed"]
    avoidable = float(np.mean(nmac["closed"] & ~nmac["oracle"]))  # the oracle avoided them
    ratio = rates["straight"]["nmac"] / closed["nmac"] if closed["nmac"] > 0 else float("inf")
    print(f"ratio={ratio:.2f} nmac_closed={closed['nmac']:.4f} nmac_open={rates['open']['nmac']:.4f} "
          f"nmac_straight={rates['straight']['nmac']:.4f} nmac_oracle={rates['oracle']['nmac']:.4f} "
          f"box_incursions={closed['box_incursions']:.4f} late_popups={closed['late_popups']:.4f} "
          f"arrived={closed['arrived']:.4f} per_s={closed['per_s']:.1f} "
          f"replans_per_s={closed['replans_per_s']:.0f} avoidable={avoidable:.4f}")


if __name__ == "__main__":
    main()
