"""Result files every job writes the same way: atomically (temporary file, then rename),
one file per finished piece of work, so an interrupted run keeps what it computed."""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import socket
import time
from contextlib import contextmanager
from pathlib import Path

from verify import write_atomic, write_json_atomic


def fingerprint(*identity) -> str:
    """A short name for what computes a result (its configuration), so that a resumed run
    never mixes in the results of another."""
    return hashlib.sha1("|".join(map(repr, identity)).encode()).hexdigest()[:10]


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


@contextmanager
def job_status(out_dir: Path):
    """`status.json` in a run directory: "running" (with the pid and host) while the body
    runs, then "done", "interrupted" (ctrl-c) or "failed" with the reason, so a report
    over many runs can tell a finished run from one still going or one that died."""
    path = Path(out_dir) / "status.json"
    started = time.time()
    base = {"pid": os.getpid(), "host": socket.gethostname(), "started": started}
    write_json_atomic(path, {"state": "running", **base})

    def end(state, reason=""):
        write_json_atomic(path, {"state": state, "reason": reason, **base, "seconds": time.time() - started})

    try:
        yield
    except (KeyboardInterrupt, SystemExit) as e:
        code = getattr(e, "code", 130)
        if code in (0, None):
            end("done")
        else:
            end("interrupted" if code == 130 else "failed", "ctrl-c" if code == 130 else f"exit status {code}")
        raise
    except BaseException as e:
        end("failed", f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
        raise
    end("done")
