"""Checkable proofs: VIPR proof of the bound + exact re-check, vs SCIP's float solve.

Instances `verify.instances.crossing(seed, n_vehicles)` (T = 20, 2-D, 5 static boxes,
1 intruder, H = 16):
- 1 UAV, seeds 0..4: the plan is SCIP's optimum, repaired to an exactly feasible plan;
  ours = `verify.prove` (gap 1e-3), then `verify.check_proof`; SCIP = `verify.solve` to
  the same gap, cold (the float solve a proof competes with) and warm-started with the
  same plan the proof gets (both sides then know the plan);
- 3 UAVs, seed 0 (the verifier's reference instance): proven gap, proof and check time.
Every proof must check VALID. Last line (medians over the 1-UAV seeds):
ratio=<SCIP cold float solve / our proof> valid=<k>/<n> … warm_ratio=<SCIP warm / our proof> …

    python -m uavjax.bench.proofs [--seeds 5] [--gap 1e-3] [--out DIR]
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time
from pathlib import Path

import verify
from verify.instances import crossing


def optimum(problem, gap):
    t0 = time.perf_counter()
    sol = verify.solve(verify.build(problem), verify.Limits(time_limit=600.0, gap=gap))
    cold = time.perf_counter() - t0
    plan, why = verify.repair(problem, sol.plan)
    if plan is None or not verify.check(problem, plan).feasible:
        raise SystemExit(f"bench.proofs: the repaired optimum is not exactly feasible ({why})")
    return plan, cold


def proof_and_check(problem, plan, directory, gap):
    t0 = time.perf_counter()
    proof = verify.prove(problem, plan, directory, verify.ProofLimits(gap=gap, time_limit=600.0))
    t_proof = time.perf_counter() - t0
    result = verify.check_proof(directory, problem)
    return proof, result, t_proof, result.seconds


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--gap", type=float, default=1e-3, help="relative gap of proofs and SCIP solves")
    parser.add_argument("--out", help="keep the proofs here (default: a temporary folder)")
    parser.add_argument("--no-coupled", action="store_true", help="skip the 3-UAV instance (smoke test)")
    args = parser.parse_args(argv)
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="uavjax-proofs-"))
    limits = verify.Limits(time_limit=600.0, gap=args.gap)
    proofs, checks, scip_warm, scip_cold, valid, n = [], [], [], [], 0, 0
    print(f"{'instance':<14}{'proof s':>9}{'check s':>9}{'nodes':>7}{'gap':>10}{'SCIP warm s':>13}{'SCIP cold s':>13}"
          f"  check")
    for seed in range(args.seeds):
        p = crossing(seed, n_vehicles=1)
        plan, cold = optimum(p, args.gap)
        t0 = time.perf_counter()
        verify.solve(verify.build(p), limits, start=plan)
        warm = time.perf_counter() - t0
        proof, result, tp, tc = proof_and_check(p, plan, root / f"uav1-seed{seed}", args.gap)
        n, valid = n + 1, valid + result.valid
        proofs.append(tp)
        checks.append(tc)
        scip_warm.append(warm)
        scip_cold.append(cold)
        print(f"{'1 UAV, seed ' + str(seed):<14}{tp:>9.2f}{tc:>9.2f}{proof.nodes:>7}{proof.gap:>10.2e}{warm:>13.2f}"
              f"{cold:>13.2f}  {'VALID' if result.valid else result.reason}", flush=True)
    gap3, tp3, tc3 = math.nan, math.nan, math.nan
    if not args.no_coupled:
        p = crossing(0)
        plan, cold3 = optimum(p, args.gap)
        proof3, result3, tp3, tc3 = proof_and_check(p, plan, root / "uav3-seed0", args.gap)
        n, valid, gap3 = n + 1, valid + result3.valid, proof3.gap
        print(f"{'3 UAVs, seed 0':<14}{tp3:>9.2f}{tc3:>9.2f}{proof3.nodes:>7}{gap3:>10.2e}{'':>13}{cold3:>13.2f}"
              f"  {'VALID' if result3.valid else result3.reason}")
    print(f"proofs in {root}")
    med = statistics.median
    both = [a + b for a, b in zip(proofs, checks)]
    print(f"ratio={med(scip_cold) / med(proofs):.2f} valid={valid}/{n} proof_median_s={med(proofs):.2f} "
          f"check_median_s={med(checks):.2f} proof_check_median_s={med(both):.2f} "
          f"scip_cold_median_s={med(scip_cold):.2f} scip_warm_median_s={med(scip_warm):.2f} "
          f"warm_ratio={med(scip_warm) / med(proofs):.2f} "
          f"gap_3uav={gap3:.2e} proof_3uav_s={tp3:.2f} check_3uav_s={tc3:.2f}")


if __name__ == "__main__":
    main()
