"""Risk grids: batched DBVF in JAX vs scipy in a loop; one 8,000,000-cell map certified;
the online planner on the three chapter-4 scenarios.

1. 4,096 different 800-cell grids (40 × 20, 20 % random obstacles, random goals): ours =
   `jax.vmap(risk.dbvf)` in one jitted call (compiled beforehand; king moves, the thesis's
   DBVF); reference = for each grid, build its graph and run
   `scipy.sparse.csgraph.dijkstra` from the goal. Every distance is compared.
2. One 2,000 × 4,000 layout (walls with gaps, 10 % random obstacles, octile moves):
   `uavjax.grids.maps.plan` — graph, Dijkstra, exact potentials, the certificate in Q(√2).
3. `uavjax.grids.online.fly_online` on easy / medium / hard with each window solver: steps, per-
   step planning time, window plans the certificate did not prove optimal.
Last line: ratio=<scipy loop / batched DBVF> certified_8M_s=… online_steps=… …

    python -m uavjax.bench.grid [--grids 4096] [--rows 2000 --cols 4000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def batched(n: int, rows: int = 40, cols: int = 20, seed: int = 0):
    import jax
    import jax.numpy as jnp
    from scipy.sparse.csgraph import dijkstra

    from uavjax.grids import risk
    from uavjax.grids.maps import graph_to_goal
    from verify.grid import GridProblem

    rng = np.random.default_rng(seed)
    free = rng.random((n, rows, cols)) > 0.2
    goals = np.stack([rng.integers(0, rows, n), rng.integers(0, cols, n)], axis=1)
    free[np.arange(n), goals[:, 0], goals[:, 1]] = True
    fn = jax.jit(jax.vmap(risk.dbvf))
    f, g = jnp.asarray(free), jnp.asarray(goals)
    jax.block_until_ready(fn(f, g))  # compile
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        ours = jax.block_until_ready(fn(f, g))
        best = min(best, time.perf_counter() - t0)
    t0 = time.perf_counter()
    ref = np.empty((n, rows, cols))
    for i in range(n):
        p = GridProblem(free[i], tuple(goals[i]), tuple(goals[i]), "king")
        d = dijkstra(graph_to_goal(p), indices=goals[i, 0] * cols + goals[i, 1]).reshape(rows, cols)
        ref[i] = np.where(free[i], d, np.inf)
    t_ref = time.perf_counter() - t0
    ours = np.asarray(ours)
    agree = bool(np.array_equal(np.isinf(ours), np.isinf(ref)) and np.all(ours[np.isfinite(ref)] == ref[np.isfinite(ref)]))
    return best, t_ref, agree


def layout(rows: int, cols: int, seed: int = 0) -> np.ndarray:
    """Walls across the map with one gap each (a detour every eighth of the way) and 10 %
    scattered obstacles."""
    rng = np.random.default_rng(seed)
    free = np.ones((rows, cols), bool)
    for k in range(1, 8):
        c = k * cols // 8
        free[:, c : c + max(cols // 200, 1)] = False
        gap = rng.integers(0, rows - rows // 20)
        free[gap : gap + rows // 20, c : c + max(cols // 200, 1)] = True
    free &= rng.random((rows, cols)) > 0.1
    free[0, 0] = free[-1, -1] = True
    return free


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grids", type=int, default=4096)
    parser.add_argument("--rows", type=int, default=2000)
    parser.add_argument("--cols", type=int, default=4000)
    parser.add_argument("--methods", nargs="+", default=["milp", "dp", "floyd"])
    args = parser.parse_args(argv)

    import jax

    from uavjax.grids import maps as grid
    from uavjax.grids.online import OnlineConfig, fly_online
    from uavjax.studies.chapter4 import grid_scenario
    from verify.grid import GridProblem

    t_ours, t_ref, agree = batched(args.grids)
    print(f"batched DBVF, {args.grids} grids of 800 cells ({jax.default_backend()}): ours {t_ours * 1e3:.1f} ms, "
          f"scipy loop {t_ref:.2f} s, ratio {t_ref / t_ours:.1f}, distances equal: {agree}", flush=True)

    free = layout(args.rows, args.cols)
    problem = GridProblem(free, (0, 0), (args.rows - 1, args.cols - 1), "octile")
    t0 = time.perf_counter()
    big = grid.plan(problem)
    t_big = time.perf_counter() - t0
    cert = big.certificate
    print(f"{args.rows * args.cols:,} cells: path {big.length:.3f} in {big.plan_s:.2f} s, certificate "
          f"{'optimal' if cert.optimal else 'FAILED: ' + cert.reason} in {big.certify_s:.2f} s "
          f"({cert.arcs:,} reduced costs), total {t_big:.2f} s", flush=True)

    steps, per_step, uncertified = {}, {m: [] for m in args.methods}, 0
    for name in ("easy", "medium", "hard"):
        for m in args.methods:
            f = fly_online(grid_scenario(name), OnlineConfig(method=m))
            steps.setdefault(name, set()).add(len(f.path) - 1)
            per_step[m].append(1e3 * float(np.mean(f.plan_s)))
            uncertified += f.uncertified
            print(f"online {name:<6} {m:<6} steps {len(f.path) - 1:>3}  per step {per_step[m][-1]:7.2f} ms  "
                  f"uncertified {f.uncertified}  reached {f.reached}", flush=True)
    same = all(len(s) == 1 for s in steps.values())
    online = "/".join("|".join(str(x) for x in sorted(steps[n])) for n in ("easy", "medium", "hard"))
    ms = " ".join(f"per_step_ms_{m}={np.mean(v):.2f}" for m, v in per_step.items())
    print(f"ratio={t_ref / t_ours:.1f} certified_8M_s={t_big:.2f} certificate_8M={'optimal' if cert.optimal else 'failed'} "
          f"dbvf_equal={agree} online_steps={online} solvers_agree={same} online_uncertified={uncertified} {ms}")


if __name__ == "__main__":
    main()
