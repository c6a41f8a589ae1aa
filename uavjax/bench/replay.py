"""Replay at archive scale: a recording of days of thousands of aircraft, read, placed and
sampled, against pandas reading the same file.

The recording is made here: `--aircraft` aircraft, each flying 1-3 flights of 5-30 min
at a random time of `--days` days, reported every second (with 3 % of reports lost and
their positions' repeats), with turns (a turn rate redrawn every minute, up to 3 deg/s)
and climbs (a vertical rate redrawn every minute, up to 8 m/s) at 30-3,000 m, in today's
CSV columns (timestamp, icao24, latitude, longitude, altitude ft, groundspeed kt, track,
vertical_rate ft/min). Ours, in a fresh process with the recording cache off (the first
read of the file): `read_recording`, both placements (`replay.prepare`: in_place about
the busiest box, transplant) and `--scenarios` scenarios sampled in each (`sample`,
by chunks of 1,024 as `uavjax eval` does, compiled in the timer: a user's run compiles
it). The reference: `pandas.read_csv` of the
same file, default C engine, nothing else. Both read the file from the page cache (it is
read once before either; numba's compile of the reader, kept on disk after a user's first
run, is made before on a small file). The same flights are then spread over 10x the
days, and ours run again: memory follows the rows, not the span, when the peak RSS stays
the same.

Last line: ratio=<ours rows/s ÷ pandas' rows/s> rows=… aircraft=… span_days=…
peak_rss_gib=… span_rss_ratio=<peak RSS over 10x the span ÷ this one's> ours_s=…
pandas_s=… read_s=… place_s=… sample_s=… compile_s=<the sampler's, of sample_s>
cached_ratio=<ours with the file's cache ÷ pandas> ratio_without_compile=<ours less the
sampler's compile ÷ pandas>

    python -m uavjax.bench.replay [--aircraft 5000] [--days 3] [--scenarios 4096]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CHUNK = 1024  # scenarios sampled at once, as `uavjax eval` does
CENTRE = (47.45, 8.56)  # Zurich airport: the flights fly within 60 km of it


def flights(aircraft: int, days: float, seed: int = 0):
    """The recording's rows, in time order: (timestamp s, aircraft index, lat, lon,
    altitude ft, groundspeed kt, track deg, vertical rate ft/min)."""
    import pymap3d

    rng = np.random.default_rng(seed)
    count = rng.integers(1, 4, aircraft)
    owner = np.repeat(np.arange(aircraft), count)
    n = len(owner)
    start = np.round(rng.uniform(0, days * 86400 - 1500, n))
    length = rng.integers(300, 1800, n)
    at = np.r_[0, np.cumsum(length)]
    flight = np.repeat(np.arange(n), length)
    t = np.arange(at[-1]) - at[flight]  # s since the flight's start
    minute = flight * 30 + t // 60  # turn rate and climb redrawn every minute
    turn = np.radians(rng.uniform(-3, 3, n * 30 + 30))[minute] * (rng.random(n * 30 + 30) < 0.5)[minute]
    climb = rng.uniform(-8, 8, n * 30 + 30)[minute] * (rng.random(n * 30 + 30) < 0.4)[minute]
    speed = rng.uniform(30, 120, n)[flight]
    # integrate per flight: heading and altitude as running sums restarted at each flight
    heading = np.cumsum(turn)
    heading = heading - np.repeat(heading[at[:-1]] - turn[at[:-1]], length) + rng.uniform(0, 2 * np.pi, n)[flight]
    z = np.cumsum(climb)
    z = np.clip(z - np.repeat(z[at[:-1]] - climb[at[:-1]], length) + rng.uniform(30, 3000, n)[flight], 30, 4000)
    ve, vn = speed * np.sin(heading), speed * np.cos(heading)
    east, north = np.cumsum(ve), np.cumsum(vn)
    east = east - np.repeat(east[at[:-1]], length) + rng.uniform(-60e3, 60e3, n)[flight]
    north = north - np.repeat(north[at[:-1]], length) + rng.uniform(-60e3, 60e3, n)[flight]
    lat, lon, _ = pymap3d.enu2geodetic(east, north, 0.0, *CENTRE, 0.0)
    keep = rng.random(len(t)) > 0.03
    stale = rng.random(len(t)) < 0.02  # a receiver repeating the last position
    lat, lon = np.where(stale, np.roll(lat, 1), lat), np.where(stale, np.roll(lon, 1), lon)
    rows = (start[flight] + t, owner[flight], lat, lon, z / 0.3048, speed * 3600 / 1852, np.degrees(heading) % 360,
            climb * 60 / 0.3048)
    order = np.argsort(rows[0][keep], kind="stable")
    return [c[keep][order] for c in rows]


def write_csv(path: Path, rows, t0: float = 1.7e9) -> None:
    """The rows as today's CSV, formatted by numpy in blocks."""
    time_, owner, lat, lon, alt, gs, trk, vr = rows
    names = np.array([f"{0x300000 + k:06x}" for k in range(int(owner.max()) + 1)])
    with open(path, "w") as f:
        f.write("timestamp,icao24,latitude,longitude,altitude,groundspeed,track,vertical_rate\n")
        for lo in range(0, len(time_), 1_000_000):
            s = slice(lo, lo + 1_000_000)
            cols = [np.char.mod("%.0f", time_[s] + t0), names[owner[s]], np.char.mod("%.6f", lat[s]),
                    np.char.mod("%.6f", lon[s]), np.char.mod("%.0f", alt[s]), np.char.mod("%.1f", gs[s]),
                    np.char.mod("%.1f", trk[s]), np.char.mod("%.0f", vr[s])]
            block = cols[0]
            for c in cols[1:]:
                block = np.char.add(np.char.add(block, ","), c)
            f.write("\n".join(block.tolist()) + "\n")


def child(path: str, scenarios: int) -> dict:
    """Ours on `path` in this process: seconds per stage and the peak RSS (GiB)."""
    import resource

    import jax

    from uavjax.sim import replay
    from uavjax.sim.recording import read_recording
    from uavjax.sim.scenario import ScenarioConfig, sample

    base = dict(family="replay", recording=path, airspace=(6000.0, 6000.0, 1500.0), uav_altitude=(100.0, 600.0),
                n_intruders=(0, 6), horizon=120)
    t0 = time.perf_counter()
    recording = read_recording(path, progress=False)
    t1 = time.perf_counter()
    cfgs = [ScenarioConfig(**base, placement=p) for p in replay.PLACEMENTS]
    placed = [replay.replay_traffic(c) for c in cfgs]
    t2 = time.perf_counter()
    compile_s = 0.0
    for c in cfgs:  # by chunks, as `uavjax eval` samples (eval.chunk_size)
        n = min(CHUNK, scenarios)
        t = time.perf_counter()
        compiled = sample.lower(jax.random.key(0), c, n, 0).compile()
        compile_s += time.perf_counter() - t
        for start in range(0, scenarios, n):
            jax.block_until_ready(compiled(jax.random.key(0), start))
    t3 = time.perf_counter()
    return {"read_s": t1 - t0, "place_s": t2 - t1, "sample_s": t3 - t2, "compile_s": compile_s, "seconds": t3 - t0,
            "rows": int(len(recording.time)), "flights": recording.n_flights, "aircraft": len(recording.names),
            "usable": [p.report["usable"] for p in placed], "windows": [p.report["windows"] for p in placed],
            "peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}


def ours(path: Path, scenarios: int, cache: str = "off") -> dict:
    env = {**os.environ, "UAVJAX_CACHE": cache}
    out = subprocess.run([sys.executable, "-m", "uavjax.bench.replay", "--child", str(path), "--scenarios",
                          str(scenarios)], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--aircraft", type=int, default=5000)
    parser.add_argument("--days", type=float, default=3.0)
    parser.add_argument("--scenarios", type=int, default=4096)
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.child, args.scenarios)))
        return
    import pandas as pd

    with tempfile.TemporaryDirectory(prefix="uavjax-bench-replay-") as tmp:
        tmp = Path(tmp)
        t = time.perf_counter()
        rows = flights(args.aircraft, args.days)
        path, wide = tmp / "archive.csv", tmp / "archive_10x_span.csv"
        write_csv(path, rows)
        rows_wide = flights(args.aircraft, 10 * args.days)  # the same flights, 10x the span
        write_csv(wide, rows_wide)
        print(f"recording: {len(rows[0]):,} rows of {args.aircraft:,} aircraft over {args.days:g} days, "
              f"{path.stat().st_size / 2**20:.0f} MiB (made in {time.perf_counter() - t:.0f} s)")
        small = tmp / "small.csv"  # numba compiles the reader once per install and keeps it on disk: not timed
        write_csv(small, flights(20, 0.1))
        ours(small, 8)
        for p in (path, wide):
            p.read_bytes()  # both readers start from the page cache
        t = time.perf_counter()
        frame = pd.read_csv(path)
        pandas_s = time.perf_counter() - t
        assert len(frame) == len(rows[0])
        del frame
        print(f"pandas.read_csv: {pandas_s:.2f} s")
        mine = ours(path, args.scenarios)
        print(f"ours: {mine['seconds']:.2f} s (read {mine['read_s']:.2f}, place both {mine['place_s']:.2f}, "
              f"sample 2 x {args.scenarios} {mine['sample_s']:.2f}), {mine['flights']:,} flights, usable "
              f"{mine['usable']}, windows {mine['windows']}, peak RSS {mine['peak_rss_gib']:.2f} GiB")
        spread = ours(wide, args.scenarios)
        print(f"ours over {10 * args.days:g} days: {spread['seconds']:.2f} s, peak RSS "
              f"{spread['peak_rss_gib']:.2f} GiB")
        cache = str(tmp / "cache")
        ours(path, args.scenarios, cache)
        cached = ours(path, args.scenarios, cache)
        print(f"ours with the file's cache: {cached['seconds']:.2f} s (read {cached['read_s']:.2f})")
    ratio = pandas_s / mine["seconds"]  # rows/s ÷ rows/s, the same rows
    print(f"ratio={ratio:.3f} rows={mine['rows']} aircraft={mine['aircraft']} span_days={args.days:g} "
          f"peak_rss_gib={mine['peak_rss_gib']:.2f} span_rss_ratio={spread['peak_rss_gib'] / mine['peak_rss_gib']:.3f} "
          f"ours_s={mine['seconds']:.2f} pandas_s={pandas_s:.2f} read_s={mine['read_s']:.2f} "
          f"place_s={mine['place_s']:.2f} sample_s={mine['sample_s']:.2f} compile_s={mine['compile_s']:.2f} "
          f"cached_ratio={pandas_s / cached['seconds']:.3f} "
          f"ratio_without_compile={pandas_s / (mine['seconds'] - mine['compile_s']):.3f}")


if __name__ == "__main__":
    main()
