"""Writes adsb_example.csv: a small SYNTHETIC recording in the OpenSky/traffic CSV columns,
eight aircraft for 20 minutes at 1 Hz around Cincinnati Municipal (KLUK), for the replay
family's default and its tests. Run: python scripts/make_adsb_example.py"""

import csv
import math
from pathlib import Path

import numpy as np
import pymap3d

LAT0, LON0 = 39.1035, -84.4186
rng = np.random.default_rng(2016)
rows = []
for a in range(8):
    icao = f"a{rng.integers(0, 16**5):05x}"
    t = np.arange(0.0, 1200.0)
    speed = rng.uniform(50, 110)  # m/s
    heading = rng.uniform(0, 2 * math.pi)
    turn = rng.choice([0.0, rng.uniform(-0.02, 0.02)])
    start = rng.uniform(-6000, 6000, 2) - 0.5 * speed * 1200 * np.array([math.sin(heading), math.cos(heading)])
    alt = rng.uniform(300, 1200)
    climb = rng.choice([0.0, rng.uniform(-2, 2)])
    psi = heading + turn * t
    vel = speed * np.stack([np.sin(psi), np.cos(psi)], -1)
    pos = start + np.concatenate([[[0, 0]], np.cumsum(0.5 * (vel[1:] + vel[:-1]), 0)])
    z = np.clip(alt + climb * t, 150, 3000)
    lat, lon, h = pymap3d.enu2geodetic(pos[:, 0], pos[:, 1], z, LAT0, LON0, 0.0)
    for k in range(len(t)):
        rows.append([1_700_000_000 + int(t[k]), icao, f"{lat[k]:.6f}", f"{lon[k]:.6f}", f"{h[k] / 0.3048:.0f}",
                     f"{speed / (1852 / 3600):.1f}", f"{math.degrees(psi[k]) % 360:.2f}",
                     f"{climb * 60 / 0.3048 if 150 < z[k] < 3000 else 0:.0f}"])
rows.sort(key=lambda r: (r[0], r[1]))
with open(Path(__file__).resolve().parents[1] / "conf" / "data" / "adsb_example.csv", "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["timestamp", "icao24", "latitude", "longitude", "altitude", "groundspeed", "track", "vertical_rate"])
    w.writerows(rows)
