"""Encounter-model tracks per second: ours batched in JAX vs the same algorithm as a
per-track numpy loop.

Both sample tracks of `--seconds` s from the MIT LL uncorrelated encounter model
(default: the shipped low-altitude fixed-wing single-engine file): the initial network
in topological order, each second the dynamic variables' bins from the transition
tables, values uniform in their bins and re-drawn at the resample rates, 10-Hz
integration, the speed-range and ground check (docs/models.md, "Encounter model"). Ours:
`sample_tracks` jitted over `--tracks` tracks (compile timed apart); the reference: a
numpy loop, one track and one second at a time, over `--reference` tracks, its rate
scaled. Both samples' statistics are printed side by side (the same model: they agree
to sampling error). `ratio` is the compiled sampler's rate (the compile is paid once per
shape, as in `uavjax eval`); `ratio_with_compile`, one batch of `--tracks` with its
compile. Last line: ratio=… ours_tracks_per_s=… numpy_tracks_per_s=… compile_s=…
ratio_with_compile=… tracks=… seconds=…

    python -m uavjax.bench.encounters [--tracks 20000] [--reference 200] [--seconds 120]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np


def numpy_track(rng, model, seconds: int):
    """ONE track by a plain loop (the reference): (positions (S, 3) m, airspeed (S,) m/s,
    valid)."""
    from uavjax.sim.encounter_model import DYNAMIC, SUBSTEPS

    def draw(net, i, x, keep=None):
        config = sum(int(x[p]) * int(s) for p, s in zip(net.parents[i], net.strides(i)))
        row = net.counts[i][config]
        if row.sum() == 0:
            return keep
        return int(rng.choice(len(row), p=row / row.sum()))

    def value(label, b):
        e = model.edges(label)
        return 0.0 if e[b] < 0 < e[b + 1] else e[b] + (e[b + 1] - e[b]) * rng.random()

    ini, tr, idx = model.initial, model.transition, model.index
    x = [0] * len(ini.labels)
    for i in ini.order:
        x[i] = draw(ini, i, x)
    values = {d: value(d, x[idx[d]]) for d in DYNAMIC}
    z, speed, heading = value("L", x[idx["L"]]), value("v", x[idx["v"]]), 0.0
    east = north = 0.0
    pos, airspeed = [], []
    for _ in range(seconds + 1):
        pos.append((east, north, z))
        airspeed.append(speed)
        accel, climb, turn = (values[d] for d in DYNAMIC)
        for k in range(SUBSTEPS):
            tau = (k + 0.5) / SUBSTEPS
            v = speed + accel * tau
            h = math.sqrt(max(v * v - climb * climb, 0.0))
            east += h * math.sin(heading + turn * tau) / SUBSTEPS
            north += h * math.cos(heading + turn * tau) / SUBSTEPS
        z, speed, heading = z + climb, speed + accel, heading + turn
        full = list(x) + [None] * len(model.temporal)
        for i in tr.order:
            now = next(t for t, t1 in model.temporal if t1 == i)
            full[i] = draw(tr, i, full, keep=x[now])
        for (now, nxt), d in zip(model.temporal, DYNAMIC):
            changed = full[nxt] != x[now]
            x[now] = full[nxt]
            if changed or rng.random() < model.resample_rates[now]:
                values[d] = value(d, x[now])
    lo, hi = model.speed_range
    pos, airspeed = np.array(pos), np.array(airspeed)
    return pos, airspeed, bool(np.all((airspeed > lo) & (airspeed < hi)) and np.all(pos[:, 2] >= 0))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tracks", type=int, default=20_000)
    parser.add_argument("--reference", type=int, default=200, help="tracks sampled by the numpy loop")
    parser.add_argument("--seconds", type=int, default=120)
    parser.add_argument("--model", default="uncor_1200only_fwse_v1p2.txt")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    import jax

    from uavjax.sim.encounter_model import read_model, resolve_model_file, sample_tracks

    model = read_model(resolve_model_file(args.model))
    run = jax.jit(lambda k: sample_tracks(k, model, args.seconds, args.tracks))
    t0 = time.perf_counter()
    jax.block_until_ready(run(jax.random.key(0)))
    compile_s = time.perf_counter() - t0
    best = math.inf
    for r in range(args.repeats):
        t0 = time.perf_counter()
        ours = jax.device_get(run(jax.random.key(r + 1)))
        best = min(best, time.perf_counter() - t0)
    ours_per_s = args.tracks / best

    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    ref = [numpy_track(rng, model, args.seconds) for _ in range(args.reference)]
    numpy_per_s = args.reference / (time.perf_counter() - t0)

    airspeed = np.hypot(np.linalg.norm(ours.vel[..., :2], axis=-1), ours.vel[..., 2])
    stats = {
        "valid fraction": (ours.valid.mean(), np.mean([r[2] for r in ref])),
        "initial airspeed m/s": (airspeed[:, 0].mean(), np.mean([r[1][0] for r in ref])),
        "initial altitude m": (ours.pos[:, 0, 2].mean(), np.mean([r[0][0, 2] for r in ref])),
        "altitude change m": (np.mean(ours.pos[:, -1, 2] - ours.pos[:, 0, 2]),
                              np.mean([r[0][-1, 2] - r[0][0, 2] for r in ref])),
        "distance flown m": (np.mean(np.linalg.norm(ours.pos[:, -1, :2], axis=-1)),
                             np.mean([np.linalg.norm(r[0][-1, :2]) for r in ref])),
    }
    print(f"{'':24s} {'ours':>12s} {'numpy':>12s}")
    for name, (a, b) in stats.items():
        print(f"{name:24s} {a:12.3f} {b:12.3f}")
    print(f"ours: {args.tracks} tracks of {args.seconds} s in {best:.3f} s (compile {compile_s:.1f} s); numpy: "
          f"{args.reference} tracks at {numpy_per_s:.1f} tracks/s")
    once = args.tracks / (best + compile_s) / numpy_per_s  # a single batch, its compile included
    print(f"ratio={ours_per_s / numpy_per_s:.1f} ours_tracks_per_s={ours_per_s:.1f} "
          f"numpy_tracks_per_s={numpy_per_s:.2f} compile_s={compile_s:.1f} ratio_with_compile={once:.1f} "
          f"tracks={args.tracks} seconds={args.seconds}")


if __name__ == "__main__":
    main()
