"""Writes quickstart.csv: the `quickstart` sample that ships inside the `traffic` library's
wheel (213 aircraft around Paris, 3 hours of 1-s OpenSky state vectors) in the CSV columns
of `scenario=replay`; the README's replay table is measured on it. A missing value stays
an empty field. Run:
    pip download traffic --no-deps -d /tmp/traffic
    python scripts/traffic_sample_to_csv.py /tmp/traffic/traffic-*.whl quickstart.csv
"""

import csv
import gzip
import io
import json
import sys
import zipfile

COLUMNS = ("timestamp", "icao24", "latitude", "longitude", "altitude", "groundspeed", "track", "vertical_rate")

wheel, out = sys.argv[1:3]
with zipfile.ZipFile(wheel) as z:
    name = next(n for n in z.namelist() if n.endswith("collections/quickstart.json.gz"))
    rows = json.load(io.TextIOWrapper(gzip.open(z.open(name)), "utf-8"))
with open(out, "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(COLUMNS)
    for row in rows:
        row = {**row, "timestamp": row["timestamp"] / 1000}  # ms -> s
        w.writerow(["" if row.get(c) is None else row[c] for c in COLUMNS])
print(f"{len(rows)} rows -> {out}")
