"""Chapter 3: Method 1 (the whole airspace re-planned every step) against Method 2 (the
fast-dynamic finite horizon), closed loop, on every formation x scenario of the study.

Both methods fly the same missions (`uavjax.studies.chapter3.mission`: three UAVs, two fixed boxes,
two crossing intruders first seen after take-off, ADS-B noise and dropouts, one Kalman
filter per intruder) with the same detection; every per-step plan is solved by SCIP,
repaired and checked exactly (certified: feasible and within the gap of SCIP's bound).
Planning time counts building, solving and repairing each plan. Cost: Σ arrival steps +
fuel weight · Σ|f| of the flown trajectory; separation: on the smoothed path against the
TRUE intruder paths.
Last line: ratio=<Method 1 time / Method 2 time> cost_increase=<Method 2's total cost /
Method 1's - 1> los_count=… uncertified=… …

    python -m uavjax.bench.horizon [--out DIR] [--formations linear ...] [--scenarios 1 2]
"""

from __future__ import annotations

import argparse
import tempfile


def main(argv=None) -> None:
    from uavjax.studies.chapter3 import FORMATIONS, SCENARIOS, Chapter3Config, run_chapter3

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", help="keep the flights, table and figures here (default: a temporary folder)")
    parser.add_argument("--formations", nargs="+", default=list(FORMATIONS))
    parser.add_argument("--scenarios", nargs="+", type=int, default=list(SCENARIOS))
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    study = Chapter3Config(formations=tuple(args.formations), scenarios=tuple(args.scenarios))
    out = args.out or tempfile.mkdtemp(prefix="uavjax-horizon-")
    summary = run_chapter3(study, out, progress=not args.no_progress, plot=True)
    print(f"flights, ch3.json and figures in {out}")
    t = summary["totals"]
    print(f"ratio={t['ratio']:.2f} cost_increase={t.get('cost_increase', float('nan')):.4f} los_count={t['los_count']} "
          f"uncertified={t['uncertified']} failed={t['failed']} "
          f"worst_cost_increase={t.get('worst_cost_increase', float('nan')):.4f} "
          f"planning_s_fixed={t['planning_s_fixed']:.1f} planning_s_dynamic={t['planning_s_dynamic']:.1f} "
          f"missions={len(summary['table'])}")


if __name__ == "__main__":
    main()
