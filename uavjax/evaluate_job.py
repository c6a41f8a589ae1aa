"""The `uavjax eval` job: chunked, resumable evaluation of a batch of encounters.

Scenarios are evaluated `chunk_size` at a time by ONE compiled function (the last chunk
is padded, never recompiled). Each finished chunk is written atomically to
`chunks/` in the Hydra run directory, so an interrupted run loses nothing: rerun with
the same `hydra.run.dir` and the finished chunks are reused. At the end the job writes
`scenarios.csv` (one row per scenario), `summary.json`, `eval.png` and, with
planner=relax, the certified sample in `certify/` and `certify.png`.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from verify import write_atomic

from .adsb import RecordingError
from .cli import fail
from .config import register, to_static
from .evaluate import SafetyConfig
from .scenario import ScenarioConfig


def build_setup(cfg):
    """The frozen Setup of a composed config; a bad value exits with one line naming it."""
    from verify import ContractError

    from .adsb import AdsbConfig
    from .cli import conf_dir
    from .pipeline import Setup
    from .planners import PlannerConfig
    from .tracking import TrackerConfig

    try:
        scenario = to_static(ScenarioConfig, cfg.scenario)
        if scenario.recording and not os.path.isabs(scenario.recording) and not os.path.exists(scenario.recording):
            shipped = os.path.join(conf_dir(), scenario.recording)
            if os.path.exists(shipped):
                scenario = dataclasses.replace(scenario, recording=shipped)
        setup = Setup(
            scenario=scenario,
            adsb=to_static(AdsbConfig, cfg.adsb),
            tracking=to_static(TrackerConfig, cfg.tracking),
            safety=to_static(SafetyConfig, cfg.safety),
            planner=to_static(PlannerConfig, cfg.planner),
        )
        for name in ("n_scenarios", "chunk_size"):
            if cfg[name] < 1:
                raise ValueError(f"{name}: must be >= 1, got {cfg[name]}")
        verify_limits(cfg.verify)
        if setup.planner.name == "bayes_grid":
            from .bayes_grid import StudyConfig

            to_static(StudyConfig, cfg.grid)
        if setup.planner.name == "horizon":
            from .chapter3 import StudyConfig

            to_static(StudyConfig, cfg.horizon)
        if scenario.family == "replay":
            from .scenario import recorded_grid

            recorded_grid(scenario.recording, tuple(scenario.reference), scenario.dt)
    except (ValueError, TypeError, ContractError, RecordingError) as e:
        fail(str(e).splitlines()[0])
    return setup


def verify_limits_default():
    from .config import VerifySchema

    return verify_limits(VerifySchema())


def verify_limits(node):
    """The SCIP limits of `verify.*` (checked: errors name the field)."""
    import verify

    if node.sample < 0:
        raise ValueError(f"verify.sample: must be >= 0, got {node.sample}")
    if not node.time_limit > 0:
        raise ValueError(f"verify.time_limit: must be > 0 s, got {node.time_limit}")
    if not node.gap >= 0:
        raise ValueError(f"verify.gap: must be >= 0, got {node.gap}")
    return verify.Limits(time_limit=float(node.time_limit), gap=float(node.gap))


def run_hydra(args: list[str], config_dir: str) -> None:
    import hydra

    register()
    sys.argv = ["uavjax eval", *args]
    hydra.main(config_path=config_dir, config_name="eval", version_base=None)(run)()


def _fingerprint(*identity) -> str:
    """Names the chunks of one configuration, so a resumed run never mixes in another's."""
    return hashlib.sha1("|".join(map(repr, identity)).encode()).hexdigest()[:10]


def run(cfg) -> dict:
    """The Hydra task: evaluate cfg.n_scenarios encounters and write the results."""
    import logging

    from hydra.core.hydra_config import HydraConfig

    for noisy in ("jax", "matplotlib"):  # Hydra sets the root logger to INFO
        logging.getLogger(noisy).setLevel(logging.WARNING)
    setup = build_setup(cfg)
    limits = verify_limits(cfg.verify)
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    if setup.planner.name == "bayes_grid":  # the chapter-4 grid study, not the encounter batch
        from .bayes_grid import StudyConfig, run_study

        return run_study(to_static(StudyConfig, cfg.grid), out_dir, cfg.seed, cfg.progress, cfg.plot)
    if setup.planner.name == "horizon":  # the chapter-3 closed-loop formation study
        from .chapter3 import StudyConfig, run_study

        return run_study(to_static(StudyConfig, cfg.horizon), out_dir, cfg.seed, cfg.progress, cfg.plot)
    return evaluate_run(setup, cfg.n_scenarios, cfg.seed, out_dir, cfg.chunk_size, cfg.progress, cfg.plot,
                        cfg.plot_scenarios, cfg.resume, cfg.verify.sample, limits)


def evaluate_run(setup, n_scenarios: int, seed: int, out_dir: Path, chunk_size: int = 1024, progress: bool = True,
                 plot: bool = True, plot_scenarios: int = 4, resume: bool = True, certify: int = 16,
                 limits=None) -> dict:
    """Evaluate scenarios 0 .. n_scenarios-1 of `seed` into `out_dir`; with planner=relax,
    certify the first `certify` of them (at most one chunk) within `limits`; returns the summary."""
    import jax

    from . import certified
    from .pipeline import eval_chunk

    out_dir.mkdir(parents=True, exist_ok=True)
    chunk_dir = out_dir / "chunks"
    chunk_dir.mkdir(exist_ok=True)
    chunk = min(chunk_size, n_scenarios)
    n_plot = min(plot_scenarios, chunk) if plot else 0
    n_certify = min(certify, chunk) if setup.planner.name == "relax" else 0
    n_keep = max(n_plot, n_certify)
    tag = _fingerprint(setup, seed, chunk, n_keep)
    certify_dir = out_dir / "certify"
    bundles = certified.bundle_paths(certify_dir, tag, range(n_certify))
    key = jax.random.key(seed)
    starts = list(range(0, n_scenarios, chunk))
    compiled, compile_s, run_s, computed = None, 0.0, 0.0, 0
    parts = []

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    console = Console(stderr=True)
    bar = Progress(TextColumn("eval"), BarColumn(), MofNCompleteColumn(), TextColumn("scenarios"),
                   TimeRemainingColumn(), console=console, disable=not progress)
    try:
        with bar:
            task = bar.add_task("eval", total=n_scenarios)
            for start in starts:
                path = chunk_dir / f"chunk-{tag}-{start:09d}.npz"
                if resume and path.exists():
                    with np.load(path) as f:
                        parts.append({k: f[k] for k in f.files})
                else:
                    if compiled is None:
                        t0 = time.perf_counter()
                        compiled = eval_chunk.lower(setup, key, start, chunk, n_keep).compile()
                        compile_s = time.perf_counter() - t0
                    t0 = time.perf_counter()
                    metrics, sizes, planned, keep = jax.device_get(compiled(key, start))
                    run_s += time.perf_counter() - t0
                    computed += chunk
                    part = {f"m_{k}": v for k, v in vars(metrics).items()}
                    part.update({f"n_{k}": v for k, v in sizes.items()})
                    part.update({f"p_{k}": v for k, v in planned.items()})
                    if start == 0 and n_keep:
                        scenario, flight, _ = keep
                        part.update({f"s_{k}": v[:n_plot] for k, v in vars(scenario).items()})
                        part["f_states"] = flight.states[:n_plot]
                        if n_certify:  # before the chunk: a saved chunk 0 means its bundles exist
                            certify_dir.mkdir(exist_ok=True)
                            certified.write_bundles(setup, keep, bundles)
                    write_atomic(path, lambda f, part=part: np.savez(f, **part))
                    parts.append(part)
                bar.update(task, completed=min(start + chunk, n_scenarios))
        records = []
        if n_certify:
            limits = limits or verify_limits_default()
            certify_bar = Progress(TextColumn("certify"), BarColumn(), MofNCompleteColumn(), TextColumn("plans (SCIP)"),
                                   TimeRemainingColumn(), console=console, disable=not progress)
            with certify_bar:
                done = certify_bar.add_task("certify", total=n_certify)
                records = certified.certify_sample(bundles, limits, _fingerprint(limits),
                                                lambda n: certify_bar.update(done, completed=n), resume)
    except KeyboardInterrupt:
        console.print(
            f"interrupted: {len(parts)} of {len(starts)} chunks are saved in {chunk_dir} (and every finished "
            f"certificate in {certify_dir}); rerun with hydra.run.dir={out_dir} to resume"
        )
        raise SystemExit(130)

    results = {k: np.concatenate([p[k] for p in parts])[:n_scenarios] for k in parts[0] if k[:2] in ("m_", "n_", "p_")}
    rows = scenario_rows(results, certified.rows_by_index(records))
    summary = summarise(results, setup, n_scenarios, seed)
    summary["certified_sample"] = certified.summarise(records)
    summary["timing"] = {
        "compile_s": compile_s,
        "run_s": run_s,
        "scenarios_computed": computed,
        "scenarios_per_s": computed / run_s if run_s > 0 else None,
        "backend": jax.default_backend(),
    }
    write_rows(out_dir / "scenarios.csv", rows)
    write_atomic(out_dir / "summary.json", lambda f: f.write(json.dumps(summary, indent=2).encode()))
    if plot and n_plot:
        first = parts[0]
        from .plots import eval_figure

        eval_figure(out_dir / "eval.png", first, results, setup)
    if plot and records:
        from .plots import certified_figure

        certified_figure(out_dir / "certify.png", records)
    print_summary(summary, console)
    console.print(f"results: {out_dir}")
    return summary


def _finite_min(a: np.ndarray, axes) -> np.ndarray:
    """Per scenario minimum; +inf where there is nothing (no intruder, no box)."""
    return np.min(a, axis=axes, initial=np.inf)


def scenario_rows(r: dict, sample_columns: dict | None = None) -> list[dict]:
    """One flat record per scenario (`sample_columns`: the certified sample's extra
    columns, by scenario index; blank for the others)."""
    per = {
        "uavs": r["n_uavs"],
        "intruders": r["n_intruders"],
        "boxes": r["n_boxes"],
        "popups": r["n_popups"],
        "min_horizontal_m": _finite_min(r["m_min_horizontal"], (1, 2)),
        "min_vertical_m": _finite_min(r["m_min_vertical"], (1, 2)),
        "min_uav_horizontal_m": _finite_min(r["m_min_horizontal_uav"], (1, 2)),
        "min_box_distance_m": _finite_min(r["m_box_distance"], (1, 2)),
        "min_popup_distance_m": _finite_min(r["m_popup_distance"], (1, 2)),
        "nmac": r["m_nmac"],
        "well_clear_loss": r["m_well_clear_loss"],
        "arrived": np.sum(r["m_arrival_step"] >= 0, axis=1),
        "last_arrival_step": np.max(r["m_arrival_step"], axis=1),
        "path_length_m": np.sum(r["m_path_length"], axis=1),
        "fuel_Ns": np.sum(r["m_fuel"], axis=1),
        "track_rmse_10s_m": r["m_track_rmse"][:, 0],
        "track_rmse_30s_m": r["m_track_rmse"][:, 1],
    }
    if "p_cost" in r:
        per["relax_cost"] = r["p_cost"]
        per["relax_violation"] = r["p_violation"]
    n = len(per["uavs"])
    rows = [{"index": i, **{k: v[i].item() for k, v in per.items()}} for i in range(n)]
    if sample_columns:
        blank = {k: np.nan for k in next(iter(sample_columns.values()))}
        rows = [{**row, **{k: float(v) for k, v in sample_columns.get(row["index"], blank).items()}} for row in rows]
    return rows


def write_rows(path: Path, rows: list[dict]) -> None:
    def fmt(v):
        if isinstance(v, float):
            return "" if not math.isfinite(v) else f"{v:.6g}"
        return v

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    for row in rows:
        w.writerow({k: fmt(v) for k, v in row.items()})
    write_atomic(path, lambda f: f.write(buf.getvalue().encode()))


def _stat(x: np.ndarray) -> dict | None:
    x = x[np.isfinite(x)]
    if not x.size:
        return None
    return {
        "min": float(x.min()),
        "p5": float(np.percentile(x, 5)),
        "median": float(np.median(x)),
        "mean": float(x.mean()),
        "max": float(x.max()),
    }


def summarise(r: dict, setup, n: int, seed: int) -> dict:
    """Batch-level safety and efficiency figures (JSON-ready, no inf/NaN)."""
    active_uavs = int(r["n_uavs"].sum())
    pairs = np.isfinite(r["m_min_horizontal"])
    box_pairs = np.isfinite(r["m_box_distance"])
    pop_pairs = np.isfinite(r["m_popup_distance"])
    min_h = _finite_min(r["m_min_horizontal"], (1, 2))
    return {
        "n_scenarios": n,
        "seed": seed,
        "scenario_family": setup.scenario.family,
        "dim": setup.scenario.dim,
        "planner": setup.planner.name,
        "planner_settings": dataclasses.asdict(setup.planner),
        "uavs": active_uavs,
        "intruders": int(r["n_intruders"].sum()),
        "uav_intruder_pairs": int(pairs.sum()),
        "nmac_events": int(r["m_nmac"].sum()),
        "scenarios_with_nmac": int((r["m_nmac"] > 0).sum()),
        "well_clear_loss_events": int(r["m_well_clear_loss"].sum()),
        "scenarios_with_well_clear_loss": int((r["m_well_clear_loss"] > 0).sum()),
        "min_horizontal_separation_m": _stat(min_h),
        "box_incursions": int((r["m_box_distance"] < 0).sum()),
        "uav_box_pairs": int(box_pairs.sum()),
        "popup_incursions": int((r["m_popup_distance"] < 0).sum()),
        "uav_popup_pairs": int(pop_pairs.sum()),
        "arrived_fraction": float((r["m_arrival_step"] >= 0).sum() / max(active_uavs, 1)),
        "arrival_step": _stat(r["m_arrival_step"][r["m_arrival_step"] >= 0].astype(float)),
        "path_length_m": _stat(r["m_path_length"][r["m_path_length"] > 0]),
        "fuel_Ns": _stat(r["m_fuel"][r["m_path_length"] > 0]),
        "track_rmse_10s_m": _stat(r["m_track_rmse"][:, 0]),
        "track_rmse_30s_m": _stat(r["m_track_rmse"][:, 1]),
        **({"relax_cost": _stat(r["p_cost"].astype(float)),
            "relax_violation": _stat(r["p_violation"].astype(float)),
            "relax_violation_free_fraction": float(np.mean(r["p_violation"] <= 1e-6))} if "p_cost" in r else {}),
    }


def print_summary(s: dict, console) -> None:
    from rich.table import Table

    t = Table(title=f"uavjax eval: {s['n_scenarios']} {s['scenario_family']} scenarios, planner {s['planner']}")
    t.add_column("metric")
    t.add_column("value", justify="right")
    pct = lambda a, b: f"{a} ({100 * a / b:.1f} %)" if b else str(a)
    n = s["n_scenarios"]
    t.add_row("UAVs / intruders", f"{s['uavs']} / {s['intruders']}")
    t.add_row("NMAC events", f"{s['nmac_events']} in {pct(s['scenarios_with_nmac'], n)} scenarios")
    t.add_row("loss of well clear events",
              f"{s['well_clear_loss_events']} in {pct(s['scenarios_with_well_clear_loss'], n)} scenarios")
    sep = s["min_horizontal_separation_m"]
    if sep:
        t.add_row("min horizontal separation p5 / median", f"{sep['p5']:.0f} m / {sep['median']:.0f} m")
    t.add_row("UAV-box incursions", pct(s["box_incursions"], s["uav_box_pairs"]))
    t.add_row("UAV-pop-up incursions", pct(s["popup_incursions"], s["uav_popup_pairs"]))
    t.add_row("UAVs arrived", f"{100 * s['arrived_fraction']:.1f} %")
    for key, label in (("track_rmse_10s_m", "tracking RMSE at 10 s"), ("track_rmse_30s_m", "tracking RMSE at 30 s")):
        if s[key]:
            t.add_row(label, f"{s[key]['mean']:.1f} m")
    c = s.get("certified_sample")
    if c:
        t.add_row("certified sample: repaired plans feasible", f"{c['repaired_feasible']} of {c['n']}"
                  + (f" ({c['problem_infeasible']} problem(s) infeasible)" if c["problem_infeasible"] else ""))
        if c["median_gap"] is not None:
            t.add_row("certified sample: gap to SCIP's bound median / max", f"{c['median_gap']:.2%} / {c['max_gap']:.2%}")
        t.add_row("certified sample: SCIP solved cold / warm", f"{c['solved_cold']} / {c['solved_warm']} of {c['n']}")
        t.add_row("certified sample: SCIP median s cold / warm",
                  f"{c['median_cold_s']:.2f} / {c['median_warm_s']:.2f}"
                  + (f" (speed-up {c['median_speedup']:.2f}x)" if c["median_speedup"] else ""))
    timing = s.get("timing", {})
    if timing.get("scenarios_per_s"):
        t.add_row("throughput (compile)", f"{timing['scenarios_per_s']:,.0f} scenarios/s ({timing['compile_s']:.1f} s)")
    console.print(t)
