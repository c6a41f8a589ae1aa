"""Conflict detection over a whole recording: ours (`uavjax.sim.traffic`, JAX, blocks of
pairs) against BlueSky's state-based detection (`bluesky.traffic.asas.StateBased.detect`,
numpy, and its C++ twin `cstatebased`) on the same aircraft states at the same instants.

Traffic: `--aircraft` aircraft for `--seconds` s at 1-s steps, flying straight with slow
random turns, climbs and descents in a 200 km x 200 km box between 3 and 11 km. BlueSky
gets the very states each step, as lat/lon made by the inverse of its own flat-earth
distance (`flat_earth_latlon`: both then measure the same plane, and what is compared is
the detection, not two earth models) with ground speed, track, altitude and vertical
speed; its pair (i, j) lists both orders, ours each unordered pair
once. Agreement: |pairs in conflict at some step by both| / |by either|. Minima 5 NM /
1,000 ft, look-ahead 300 s.

Last line: ratio=<BlueSky numpy time / ours> agreement=… aircraft=… pairs=… conflicts=…
c_ratio=<BlueSky C++ time / ours>

    python -m uavjax.bench.traffic [--aircraft 1000] [--seconds 600]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def synthetic(n: int, seconds: int, seed: int = 0):
    """(times (T,), pos (T, n, 3) m east, north, altitude, vel (T, n, 3) m/s)."""
    rng = np.random.default_rng(seed)
    times = np.arange(seconds + 1, dtype=float)
    heading = rng.uniform(0, 2 * np.pi, n)
    turn = rng.normal(0, np.radians(0.2), n)  # rad/s, held
    speed = rng.uniform(110, 250, n)
    climb = rng.choice([0.0, 0.0, 8.0, -8.0], n)
    pos = np.empty((len(times), n, 3))
    vel = np.empty_like(pos)
    p = np.stack([rng.uniform(-1e5, 1e5, n), rng.uniform(-1e5, 1e5, n), rng.uniform(3000, 11000, n)], -1)
    for k in range(len(times)):
        v = np.stack([speed * np.sin(heading), speed * np.cos(heading), np.where((p[:, 2] > 2500) & (p[:, 2] < 12000),
                                                                                  climb, 0.0)], -1)
        pos[k], vel[k] = p, v
        p = p + v
        heading = heading + turn
    return times, pos, vel


EARTH_RADIUS = 6371000.0  # m, BlueSky's sphere (bluesky.tools.geo)


def flat_earth_latlon(east, north):
    """Lat/lon (deg) about (0, 0) by the inverse of BlueSky's flat-earth distance
    (`kwikqdrdist`): at the equator its cos(mean latitude) stays within 1.2e-4 of 1 over
    ±100 km, so BlueSky measures the plane's own distances and bearings (to ~1 m at 5 NM)
    instead of those of another earth model."""
    return np.degrees(north / EARTH_RADIUS), np.degrees(east / EARTH_RADIUS)


def bluesky_pairs(pos, vel, detect, lookahead=300.0):
    """Pairs (i < j) in conflict at some step by BlueSky's `detect`, and its time (s)."""
    from types import SimpleNamespace

    n = pos.shape[1]
    rpz, hpz, dtl = np.full(n, 5 * 1852.0), np.full(n, 1000 * 0.3048), np.full(n, lookahead)
    ids = [str(i) for i in range(n)]
    pairs, seconds = set(), 0.0
    for p, v in zip(pos, vel):
        lat, lon = flat_earth_latlon(p[:, 0], p[:, 1])  # z is the altitude
        traffic = SimpleNamespace(ntraf=n, lat=np.asarray(lat), lon=np.asarray(lon), alt=p[:, 2].copy(),
                                  trk=np.degrees(np.arctan2(v[:, 0], v[:, 1])) % 360, gs=np.hypot(v[:, 0], v[:, 1]),
                                  vs=v[:, 2].copy(), id=ids)
        t0 = time.perf_counter()
        confpairs = detect(traffic, traffic, rpz, hpz, dtl)[0]
        seconds += time.perf_counter() - t0
        pairs.update((min(int(a), int(b)), max(int(a), int(b))) for a, b in confpairs)
    return pairs, seconds


def ours(times, pos, vel, block=256):
    """Pairs (i < j) in conflict at some step by `uavjax.sim.traffic.detect`, and its time (s)."""
    from uavjax.sim.traffic import TrafficConfig, TrafficStates, detect

    s = TrafficStates(times, pos.astype(np.float32), vel.astype(np.float32), np.ones(pos.shape[:2], bool),
                      tuple(str(i) for i in range(pos.shape[1])), np.arange(pos.shape[1]))
    t0 = time.perf_counter()  # the compile of the block function counts: it is part of every run
    rows, _ = detect(s, TrafficConfig(block=block))
    seconds = time.perf_counter() - t0
    return {(int(r["aircraft_a"]), int(r["aircraft_b"])) for r in rows if r["conflict_s"] > 0}, seconds


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--aircraft", type=int, default=1000)
    parser.add_argument("--seconds", type=int, default=600)
    parser.add_argument("--no-numpy", action="store_true", help="skip BlueSky's numpy detection (the slow one)")
    args = parser.parse_args(argv)
    from bluesky.traffic.asas.statebased import StateBased

    times, pos, vel = synthetic(args.aircraft, args.seconds)
    mine, our_s = ours(times, pos, vel)
    print(f"ours: {our_s:.1f} s (compile included), {len(mine)} pairs in conflict")
    try:
        from bluesky.traffic.asas import cstatebased

        c_pairs, c_s = bluesky_pairs(pos, vel, cstatebased.detect)
        print(f"BlueSky C++ (cstatebased): {c_s:.1f} s, {len(c_pairs)} pairs")
    except ImportError:
        c_pairs, c_s = None, float("nan")
    if args.no_numpy:
        theirs, their_s = c_pairs, float("nan")
    else:
        theirs, their_s = bluesky_pairs(pos, vel, lambda *a: StateBased.detect(None, *a))
        print(f"BlueSky numpy (StateBased): {their_s:.1f} s, {len(theirs)} pairs")
    union = mine | theirs
    agreement = len(mine & theirs) / len(union) if union else 1.0
    n = args.aircraft
    print(f"only ours: {len(mine - theirs)}, only BlueSky: {len(theirs - mine)}")
    print(f"ratio={their_s / our_s:.1f} agreement={agreement:.4f} aircraft={n} pairs={n * (n - 1) // 2} "
          f"conflicts={len(theirs)} c_ratio={c_s / our_s:.1f} steps={len(times)}")


if __name__ == "__main__":
    main()
