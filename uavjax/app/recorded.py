"""`uavjax traffic RECORDING.csv`: conflict detection over a whole recording
(`sim.traffic`), written as `conflicts.csv`, `traffic.json` and `traffic.png`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from verify import write_atomic

from ..records import write_csv
from ..sim.recording import RecordingError, read_recording
from ..sim.traffic import TrafficConfig, detect


def altitude_band(z: float) -> str:
    """The 5,000-ft band of an altitude (m)."""
    lo = int(z / 0.3048 // 5000) * 5000
    return f"{lo}-{lo + 5000} ft"


def run_traffic(path, out_dir: Path, cfg: TrafficConfig, progress: bool = True, plot: bool = True) -> dict:
    """Detect, write the files, print the table; returns traffic.json's content."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
    from rich.table import Table

    recording = read_recording(path, progress=progress)
    if len(recording.names) < 2:
        raise RecordingError(f"{path}: {len(recording.names)} aircraft: conflict detection needs two or more")
    out_dir.mkdir(parents=True, exist_ok=True)
    console = Console(stderr=True)
    with Progress(TextColumn("traffic"), BarColumn(), MofNCompleteColumn(), TextColumn(f"blocks of {cfg.time_block:g} s"),
                  TimeRemainingColumn(), console=console, disable=not progress) as bar:
        task = bar.add_task("pairs", total=1)
        enu = recording.enu()  # for the detection and the figure
        rows, per_step = detect(recording, cfg, lambda done, total: bar.update(task, completed=done, total=total),
                                enu)
    columns = ("aircraft_a", "aircraft_b", "los_s", "los_start_s", "los_end_s", "min_horizontal_m", "closest_at_s",
               "well_clear_loss_s", "conflict_s")
    table = [{k: ("" if r[k] is None else r[k]) for k in columns} for r in rows]
    if table:
        write_csv(out_dir / "conflicts.csv", table)
    else:
        write_atomic(out_dir / "conflicts.csv", lambda f: f.write((",".join(columns) + "\n").encode()))
    los_rows = [r for r in rows if r["los_s"] > 0]
    hours, bands = {}, {}
    for r in los_rows:
        hour = f"{int((recording.t0 + r['los_start_s']) // 3600 * 3600)}"
        hours[hour] = hours.get(hour, 0) + 1
        band = altitude_band(r["los_altitude_m"])
        bands[band] = bands.get(band, 0) + 1
    n_aircraft = len(recording.names)
    summary = {
        "recording": str(path), "format": recording.format, "aircraft": n_aircraft,
        "flights": recording.n_flights, "steps": len(per_step), "dt_s": cfg.dt, "time_block_s": cfg.time_block,
        "minima": {"horizontal_m": cfg.horizontal, "vertical_m": cfg.vertical, "lookahead_s": cfg.lookahead},
        "pairs": n_aircraft * (n_aircraft - 1) // 2,
        "pairs_losing_separation": len(los_rows),
        "pairs_in_predicted_conflict": sum(r["conflict_s"] > 0 for r in rows),
        "pairs_losing_well_clear": sum(r["well_clear_loss_s"] > 0 for r in rows),
        "los_pair_steps": int(per_step.sum()),
        "los_pairs_per_hour": hours, "los_pairs_per_altitude_band": bands,
        "rows_dropped": recording.dropped,
    }
    write_atomic(out_dir / "traffic.json", lambda f: f.write(json.dumps(summary, indent=1).encode()))
    if plot:
        figure(out_dir / "traffic.png", recording, enu, los_rows, per_step, cfg.dt)
    t = Table(title=f"uavjax traffic: {summary['aircraft']} aircraft, {summary['steps']} steps of {cfg.dt:g} s")
    t.add_column("")
    t.add_column("pairs", justify="right")
    for key, label in (("pairs", "all pairs"), ("pairs_losing_separation", "lost separation"),
                       ("pairs_in_predicted_conflict", f"predicted conflict ({cfg.lookahead:g} s)"),
                       ("pairs_losing_well_clear", "lost DO-365 well clear")):
        t.add_row(label, f"{summary[key]:,}")
    Console().print(t)
    console.print(f"results: {out_dir}")
    return summary


def figure(path: Path, recording, enu, los_rows, per_step, dt: float) -> None:
    """The flights from above, those of aircraft in a pair that lost separation in red;
    LoS pairs over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 5))
    thin = max(1, len(enu) // 200_000)  # an archive's rows, thinned for the drawing
    red = {r[k] for r in los_rows for k in ("aircraft_a", "aircraft_b")}
    for k in range(recording.n_flights):
        e = enu[recording.flight[k]:recording.flight[k + 1]:thin] / 1e3
        hit = recording.icao24(k) in red
        left.plot(e[:, 0], e[:, 1], lw=1.2 if hit else 0.5, color="tab:red" if hit else "0.6", zorder=2 if hit else 1)
    left.set(xlabel="east (km)", ylabel="north (km)", title=f"{len(los_rows)} pair(s) lost separation (red)")
    left.set_aspect("equal", adjustable="datalim")
    right.plot(np.arange(len(per_step)) * dt / 60, per_step, lw=1)
    right.set(xlabel="time (min)", ylabel="pairs in loss of separation", title="losses of separation over time")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
