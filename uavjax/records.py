"""Result files every job writes the same way: atomically (temporary file, then rename),
one file per finished piece of work, so an interrupted run keeps what it computed."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

from verify import write_atomic, write_json_atomic


def write_csv(path: Path, rows: list[dict]) -> None:
    """One row per dict (the first one's keys are the columns); lists as JSON."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows({k: json.dumps(v) if isinstance(v, list) else v for k, v in r.items()} for r in rows)
    write_atomic(path, lambda f: f.write(buf.getvalue().encode()))


def computed_once(path: Path, compute, resume: bool = True) -> dict:
    """The JSON record at `path`, or `compute()`'s, written there before it is returned."""
    if resume and path.exists():
        return json.loads(path.read_text())
    record = compute()
    write_json_atomic(path, record)
    return record
