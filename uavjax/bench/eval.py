"""End-to-end `eval` throughput: sample, ADS-B, track, plan, fly and score encounters.

Ours: the batched pipeline exactly as `uavjax eval` runs it (one compiled chunk function,
chunks of `--chunk` scenarios), at 1,024 and 16,384 scenarios; compile time reported
apart. Reference: the same pipeline jit-compiled for ONE scenario and called in a Python
loop, i.e. what the batching buys. Last line: ratio=… (batched vs one at a time at the
largest batch) ours_per_s=… ref_per_s=… compile_s=…

    python -m uavjax.bench.eval [--sizes 1024 16384] [--chunk 1024] [--reference 64]
"""

from __future__ import annotations

import argparse
import time


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1024, 16384])
    parser.add_argument("--chunk", type=int, default=1024)
    parser.add_argument("--reference", type=int, default=64, help="scenarios run one at a time")
    args = parser.parse_args(argv)

    import jax

    from uavjax.plan.pipeline import eval_chunk, run_one
    from uavjax.sim.setup import Setup

    setup = Setup()
    key = jax.random.key(0)
    print(f"backend={jax.default_backend()} scenario={setup.scenario.family} horizon={setup.scenario.horizon} "
          f"uavs<={setup.scenario.max_uavs} intruders<={setup.scenario.max_intruders}")
    results = {}
    for n in args.sizes:
        chunk = min(args.chunk, n)
        t0 = time.perf_counter()
        compiled = eval_chunk.lower(setup, key, 0, chunk, 0).compile()
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        for start in range(0, n, chunk):
            jax.block_until_ready(compiled(key, start))
        run_s = time.perf_counter() - t0
        results[n] = (n / run_s, compile_s)
        print(f"ours n={n}: {run_s:.2f} s, {n / run_s:,.0f} scenarios/s (compile {compile_s:.1f} s, chunk {chunk})")

    one = jax.jit(lambda i: run_one(setup, key, i).metrics)
    t0 = time.perf_counter()
    jax.block_until_ready(one(0))
    ref_compile = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(args.reference):
        jax.block_until_ready(one(i))
    ref_per_s = args.reference / (time.perf_counter() - t0)
    print(f"reference (one scenario per call): {ref_per_s:,.1f} scenarios/s (compile {ref_compile:.1f} s)")
    largest = max(results)
    ours = results[largest][0]
    compile_s = max(c for _, c in results.values())  # later sizes reuse the compiled chunk
    sizes = " ".join(f"per_s_{n}={results[n][0]:.0f}" for n in sorted(results))
    print(f"ratio={ours / ref_per_s:.1f} ours_per_s={ours:.0f} ref_per_s={ref_per_s:.1f} compile_s={compile_s:.1f} {sizes}")


if __name__ == "__main__":
    main()
