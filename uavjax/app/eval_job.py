"""The `uavjax eval` job: chunked, resumable evaluation of a batch of encounters.

Scenarios are evaluated `chunk_size` at a time by ONE compiled function (the last chunk
is padded, never recompiled). Each finished chunk is written atomically to
`chunks/` in the Hydra run directory, so an interrupted run loses nothing: rerun with
the same `hydra.run.dir` and the finished chunks are reused. At the end the job writes
`scenarios.csv` (one row per scenario), `summary.json`, `eval.png` and, with
planner=relax, the certified plans (`verify.sample`: the first N or all) in `certify/` and
`certify.png`; `status.json` says whether the run is running, done, interrupted or failed.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import verify
from verify import write_atomic

from ..records import fingerprint, job_status
from ..sim.recording import RecordingError
from ..sim.safety import SafetyConfig
from ..sim.scenario import ScenarioConfig
from . import certified
from .config import VerifySchema, conf_dir, fail, register, to_static
from .workers import Backend


def build_setup(cfg):
    """The frozen Setup of a composed config; a bad value exits with one line naming it."""
    from verify import ContractError

    from ..grids.maps import MapError
    from ..sim.adsb import AdsbConfig
    from ..sim.encounter_model import read_model, resolve_model_file
    from ..sim.replay import replay_traffic
    from ..sim.scenario import read_bundle
    from ..sim.setup import PlannerConfig, Setup
    from ..sim.tracking import TrackerConfig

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
        if "n_scenarios" in cfg:  # the eval's own keys (uavjax falsify shares the rest)
            for name in ("n_scenarios", "chunk_size"):
                if cfg[name] < 1:
                    raise ValueError(f"{name}: must be >= 1, got {cfg[name]}")
            certification(cfg.verify)
            study_settings(cfg)
        if scenario.family == "replay":
            replay_traffic(scenario)  # read and placed once, here: a bad recording is one line
        if scenario.family == "uncor":
            read_model(resolve_model_file(scenario.model_file))  # a bad model file is one line
        if scenario.family == "encounter_set":
            from ..sim.encounter_set import check

            check(scenario)  # read once, here: a set a UAV cannot fly is one line
        if scenario.family == "bundle":
            seed = int(read_bundle(scenario)["seed"])
            if "seed" in cfg and cfg.seed != seed:
                raise ValueError(f"seed: the bundle {scenario.bundle} was found with seed={seed} (its encounters and "
                                 f"ADS-B streams are that run's): replay it with seed={seed}, got {cfg.seed}")
    except MapError as e:  # a map that is not one, a start in an obstacle, a walled-off goal: bad input
        fail(str(e).splitlines()[0], code=3)
    except (ValueError, TypeError, ContractError, RecordingError) as e:
        fail(str(e).splitlines()[0])
    return setup


def study_settings(cfg):
    """(the Study, its frozen settings) that `+experiment=` selected, or None for the
    encounter batch (checked: errors name the field)."""
    if cfg.study is None:
        return None
    from ..studies.registry import STUDIES

    if cfg.study not in STUDIES:
        raise ValueError(f"study: must be one of {tuple(STUDIES)}, got {cfg.study!r}")
    study = STUDIES[cfg.study]
    return study, to_static(study.config, cfg[study.key])


@dataclass(frozen=True)
class Certification:
    """What `verify.*` asks of a run: certify the plans of its first `sample` scenarios
    (None: all), each within `limits`, by `path` (warm | cold), on `backend`."""

    sample: int | None
    limits: verify.Limits
    path: str
    backend: Backend

    def count(self, n_scenarios: int) -> int:
        return n_scenarios if self.sample is None else min(self.sample, n_scenarios)

    @property
    def tag(self) -> str:
        return certified.result_tag(self.limits, self.path)


def certification(node=None) -> Certification:
    """`verify.*` (default: VerifySchema's), checked: errors name the field."""
    import importlib.util

    node = VerifySchema() if node is None else node
    sample = node.sample
    if sample == "all":
        sample = None
    elif isinstance(sample, bool) or not isinstance(sample, int) or sample < 0:
        raise ValueError(f"verify.sample: must be 'all' or an integer >= 0, got {sample!r}")
    if not node.time_limit > 0:
        raise ValueError(f"verify.time_limit: must be > 0 s, got {node.time_limit}")
    if not node.gap >= 0:
        raise ValueError(f"verify.gap: must be >= 0, got {node.gap}")
    if node.path not in certified.PATHS:
        raise ValueError(f"verify.path: must be one of {certified.PATHS}, got {node.path!r}")
    try:
        backend = Backend(node.backend, node.workers, node.ray_address)
    except ValueError as e:
        raise ValueError(f"verify.{e}") from None
    if backend.name == "ray" and importlib.util.find_spec("ray") is None:
        raise ValueError("verify.backend: 'ray' needs Ray, which is not installed: pip install 'uavjax[ray]'")
    limits = verify.Limits(time_limit=float(node.time_limit), gap=float(node.gap))
    return Certification(sample, limits, node.path, backend)


def run_hydra(args: list[str], config_dir: str, name: str = "eval", task=None) -> None:
    """Run Hydra app `name` (its config conf/NAME.yaml) with `task` (default: the eval's)."""
    import hydra

    register()
    sys.argv = [f"uavjax {name}", *args]
    hydra.main(config_path=config_dir, config_name=name, version_base=None)(task or run)()


def run(cfg) -> dict:
    """The Hydra task: the selected study, or evaluate cfg.n_scenarios encounters; the
    results go into the Hydra run directory."""
    import logging

    from hydra.core.hydra_config import HydraConfig

    for noisy in ("jax", "matplotlib"):  # Hydra sets the root logger to INFO
        logging.getLogger(noisy).setLevel(logging.WARNING)
    setup = build_setup(cfg)
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    selected = study_settings(cfg)
    with job_status(out_dir):
        if selected is not None:
            study, settings = selected
            return study.run(settings, out_dir, cfg.seed, cfg.progress, cfg.plot)
        return evaluate_run(setup, cfg.n_scenarios, cfg.seed, out_dir, cfg.chunk_size, cfg.progress, cfg.plot,
                            cfg.plot_scenarios, cfg.resume, certification(cfg.verify))


CHUNK_FORMAT = 6  # what a chunk file implies (2: the metric `reached_goal_step`; 3: its bundles are written;
# 4: the metric `popup_warning`; 5: the metrics `closest_horizontal`,
# `closest_vertical`, `well_clear_lost`; 6: the metric `turn_probability`)


@dataclass(frozen=True)
class RunFiles:
    """Where one run's pieces live, named by a fingerprint of what computes them: chunks of
    `chunk` scenarios, the first `n_plot` scenarios kept for the figure, the plans of the
    first `n_certify` scenarios written as bundles, each by its chunk, to be certified."""

    out_dir: Path
    n_scenarios: int
    chunk: int
    n_plot: int
    n_certify: int
    tag: str

    @classmethod
    def of(cls, setup, n_scenarios: int, seed: int, out_dir: Path, chunk_size: int, n_plot: int, certify: int):
        chunk = min(chunk_size, n_scenarios)
        n_plot = min(n_plot, chunk)
        n_certify = min(certify, n_scenarios) if setup.planner.name != "straight" else 0
        return cls(out_dir, n_scenarios, chunk, n_plot, n_certify,
                   fingerprint(setup, seed, chunk, n_plot, n_certify, CHUNK_FORMAT))

    @property
    def n_keep(self) -> int:
        """Scenarios each chunk hands back whole: for the figure (chunk 0) and the bundles."""
        return max(self.n_plot, min(self.n_certify, self.chunk))

    @property
    def starts(self) -> list[int]:
        return list(range(0, self.n_scenarios, self.chunk))

    @property
    def chunk_dir(self) -> Path:
        return self.out_dir / "chunks"

    @property
    def certify_dir(self) -> Path:
        return self.out_dir / "certify"

    def chunk_path(self, start: int) -> Path:
        return self.chunk_dir / f"chunk-{self.tag}-{start:09d}.npz"

    def bundles(self, start: int = 0, stop: int | None = None) -> list[Path]:
        """The bundles of scenarios start .. stop-1 that are certified (default: all)."""
        stop = self.n_certify if stop is None else min(stop, self.n_certify)
        return certified.bundle_paths(self.certify_dir, self.tag, range(start, stop))


def _bar(console, label: str, unit: str, progress: bool):
    """A progress bar; its task's `note` field is shown after the count."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TextColumn(unit),
                    TextColumn("{task.fields[note]}"), TimeRemainingColumn(), console=console, disable=not progress)


def compute_chunks(setup, files: RunFiles, seed: int, resume: bool, done) -> tuple[list[dict], dict]:
    """Every chunk's results (flat numpy arrays: m_ metrics, n_ sizes, p_ plan summaries,
    and in chunk 0 the s_ scenarios and f_states flights kept for the figure), each
    computed by ONE compiled function and saved as soon as it is, or loaded when saved;
    a chunk writes the bundles of its plans to certify before it is saved, so a saved
    chunk means its bundles exist. `done(n)` after each chunk.
    Returns (parts, timing)."""
    import jax

    from ..plan.pipeline import eval_chunk

    files.chunk_dir.mkdir(parents=True, exist_ok=True)
    key = jax.random.key(seed)
    compiled, timing = None, {"compile_s": 0.0, "run_s": 0.0, "scenarios_computed": 0}
    parts = []
    for start in files.starts:
        path = files.chunk_path(start)
        if resume and path.exists():
            with np.load(path) as f:
                parts.append({k: f[k] for k in f.files})
        else:
            if compiled is None:
                t0 = time.perf_counter()
                compiled = eval_chunk.lower(setup, key, start, files.chunk, files.n_keep).compile()
                timing["compile_s"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            metrics, sizes, planned, keep = jax.device_get(compiled(key, start))
            timing["run_s"] += time.perf_counter() - t0
            timing["scenarios_computed"] += files.chunk
            part = {f"m_{k}": v for k, v in vars(metrics).items()}
            part.update({f"n_{k}": v for k, v in sizes.items()})
            part.update({f"p_{k}": v for k, v in planned.items()})
            if start == 0 and files.n_keep:
                scenario, flight, _ = keep
                part.update({f"s_{k}": v[: files.n_plot] for k, v in vars(scenario).items()
                             if isinstance(v, np.ndarray)})  # the arrays (a family's pairing draws are summarised)
                part["f_states"] = flight.states[: files.n_plot]
            bundles = files.bundles(start, start + files.chunk)
            if bundles:
                files.certify_dir.mkdir(exist_ok=True)
                certified.write_bundles(setup, keep, bundles)
            write_atomic(path, lambda f, part=part: np.savez(f, **part))
            parts.append(part)
        done(min(start + files.chunk, files.n_scenarios))
    return parts, timing


def evaluate_run(setup, n_scenarios: int, seed: int, out_dir: Path, chunk_size: int = 1024, progress: bool = True,
                 plot: bool = True, plot_scenarios: int = 4, resume: bool = True,
                 certify: Certification | None = None) -> dict:
    """Evaluate scenarios 0 .. n_scenarios-1 of `seed` into `out_dir`: compute the chunks,
    certify (planner=relax) the plans `certify` asks for (default: `certification()`'s),
    report; returns the summary."""
    from rich.console import Console

    certify = certify or certification()
    files = RunFiles.of(setup, n_scenarios, seed, out_dir, chunk_size, plot_scenarios if plot else 0,
                        certify.count(n_scenarios))
    console = Console(stderr=True)
    parts, records, run = [], [], None
    try:
        with _bar(console, "eval", "scenarios", progress) as bar:
            task = bar.add_task("eval", total=n_scenarios, note="")
            parts, timing = compute_chunks(setup, files, seed, resume, lambda n: bar.update(task, completed=n))
        if files.n_certify:
            with _bar(console, "certify", "plans (SCIP)", progress) as bar:
                task = bar.add_task("certify", total=files.n_certify, note="")
                show = lambda counts: bar.update(task, completed=sum(counts.values()),
                                                 note=certified.counts_line(counts))
                records, run = certified.certify_bundles(files.bundles(), certify.limits, certify.path,
                                                         certify.backend, certify.tag, show, resume)
    except KeyboardInterrupt:
        saved = len(list(files.chunk_dir.glob(f"chunk-{files.tag}-*.npz")))
        console.print(
            f"interrupted: {saved} of {len(files.starts)} chunks are saved in {files.chunk_dir} (and every finished "
            f"certificate in {files.certify_dir}); rerun with hydra.run.dir={out_dir} to resume"
        )
        raise SystemExit(130)
    return report(setup, files, seed, parts, records, run, timing, plot, console)


def report(setup, files: RunFiles, seed: int, parts: list[dict], records: list[dict], run: dict | None, timing: dict,
           plot: bool, console) -> dict:
    """`scenarios.csv`, `summary.json`, the figures and the terminal table of a finished
    run; returns the summary."""
    import jax

    n = files.n_scenarios
    results = {k: np.concatenate([p[k] for p in parts])[:n] for k in parts[0] if k[:2] in ("m_", "n_", "p_")}
    rows = scenario_rows(results, certified.rows_by_index(records))
    summary = summarise(results, setup, n, seed)
    if setup.scenario.family == "replay":
        from ..sim.replay import replay_traffic

        summary["replay"] = replay_traffic(setup.scenario).report
    if setup.scenario.family == "encounter_set":
        from ..sim.encounter_set import read_encounter_set

        data = read_encounter_set(setup.scenario.encounter_set, setup.scenario.horizon)
        summary["encounter_set"] = {"folder": setup.scenario.encounter_set, "encounters": len(data.ids),
                                    "weights": data.weights}
    summary["certification"] = certified.summarise(records, run)
    run_s = timing["run_s"]
    summary["timing"] = {**timing, "scenarios_per_s": timing["scenarios_computed"] / run_s if run_s > 0 else None,
                         "backend": jax.default_backend()}
    write_rows(files.out_dir / "scenarios.csv", rows)
    write_atomic(files.out_dir / "summary.json", lambda f: f.write(json.dumps(summary, indent=2).encode()))
    if plot and files.n_plot:
        from .plots import eval_figure

        eval_figure(files.out_dir / "eval.png", parts[0], results, setup)
    if plot and records:
        from .plots import certified_figure

        certified_figure(files.out_dir / "certify.png", records, run["gap"])
    print_summary(summary, console)
    console.print(f"results: {files.out_dir}")
    return summary


def _finite_min(a: np.ndarray, axes) -> np.ndarray:
    """Per scenario minimum; +inf where there is nothing (no intruder, no box)."""
    return np.min(a, axis=axes, initial=np.inf)


def _late_popups(r: dict) -> np.ndarray:
    """(n, C, P) bool: the UAV-pop-up incursions of pop-ups revealed too late (inside the
    UAV's braking distance, `Metrics.popup_warning`)."""
    return (r["m_popup_distance"] < 0) & (r["m_popup_warning"] < 0)


def scenario_rows(r: dict, sample_columns: dict | None = None) -> list[dict]:
    """One flat record per scenario (`sample_columns`: the certified plans' extra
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
        "late_popup_incursions": np.sum(_late_popups(r), axis=(1, 2)),
        "nmac": r["m_nmac"],
        "well_clear_loss": r["m_well_clear_loss"],
        "arrived": np.sum(r["m_reached_goal_step"] >= 0, axis=1),
        "last_arrival_step": np.max(r["m_reached_goal_step"], axis=1),
        "path_length_m": np.sum(r["m_path_length"], axis=1),
        "fuel_Ns": np.sum(r["m_fuel"], axis=1),
        "track_rmse_10s_m": r["m_track_rmse"][:, 0],
        "track_rmse_30s_m": r["m_track_rmse"][:, 1],
        "extrapolation_rmse_10s_m": r["m_extrapolation_rmse"][:, 0],
        "extrapolation_rmse_30s_m": r["m_extrapolation_rmse"][:, 1],
        "rejected_reports": np.sum(r["m_rejected_reports"], axis=1),
        "turning_tracks": np.sum(r["m_turn_probability"] > 0.5, axis=1),
        "max_turn_probability": np.max(r["m_turn_probability"], axis=1, initial=0.0),
    }
    if "p_cost" in r:
        per["relax_cost"] = r["p_cost"]
        per["relax_violation"] = r["p_violation"]
        per["replans"] = r["p_replans"]
    if "p_oracle_nmac" in r:
        per["oracle_nmac"] = r["p_oracle_nmac"]
        per["nmac_avoidable"] = ((r["m_nmac"] > 0) & (r["p_oracle_nmac"] == 0)).astype(int)
    if "p_weight" in r:
        per["weight"] = r["p_weight"].astype(float)
        per["straight_nmac"] = r["p_straight_nmac"]
        per["straight_well_clear_loss"] = r["p_straight_well_clear_loss"]
    if "p_hmd" in r:  # as MIT LL's encounter metadata: the closest approach as paired
        per.update(tca_step=r["p_tca_step"], hmd_m=r["p_hmd"].astype(float), vmd_m=r["p_vmd"].astype(float),
                   pairing_attempts=r["p_pairing_attempts"])
    n = len(per["uavs"])
    rows = [{"index": i, **{k: v[i].item() for k, v in per.items()}} for i in range(n)]
    if sample_columns:
        blank = {k: "" if isinstance(v, str) else np.nan for k, v in next(iter(sample_columns.values())).items()}
        rows = [{**row, **{k: v if isinstance(v, str) else float(v)
                           for k, v in sample_columns.get(row["index"], blank).items()}} for row in rows]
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
    weighted = {}
    if "p_weight" in r:  # an importance-weighted family: the estimates and the risk ratio
        from .risk import weighted_estimates

        est = weighted_estimates(r["p_weight"], r["m_nmac"], r["p_straight_nmac"], r["m_well_clear_loss"],
                                 r["p_straight_well_clear_loss"], seed=seed)
        weighted = {"weighted": est, "risk_ratio": est["risk_ratio"]}
    return {
        "n_scenarios": n,
        "seed": seed,
        "scenario_family": setup.scenario.family,
        "dim": setup.scenario.dim,
        "planner": setup.planner.name,
        "loop": loop_of(setup.planner),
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
        "late_popup_incursions": int(_late_popups(r).sum()),
        "uav_popup_pairs": int(pop_pairs.sum()),
        "arrived_fraction": float((r["m_reached_goal_step"] >= 0).sum() / max(active_uavs, 1)),
        "arrival_step": _stat(r["m_reached_goal_step"][r["m_reached_goal_step"] >= 0].astype(float)),
        "path_length_m": _stat(r["m_path_length"][r["m_path_length"] > 0]),
        "fuel_Ns": _stat(r["m_fuel"][r["m_path_length"] > 0]),
        "track_rmse_10s_m": _stat(r["m_track_rmse"][:, 0]),
        "track_rmse_30s_m": _stat(r["m_track_rmse"][:, 1]),
        "extrapolation_rmse_10s_m": _stat(r["m_extrapolation_rmse"][:, 0]),
        "extrapolation_rmse_30s_m": _stat(r["m_extrapolation_rmse"][:, 1]),
        "adsb_source": setup.adsb.source,
        "rejected_reports_per_track": float(r["m_rejected_reports"].sum() / max(int(r["n_intruders"].sum()), 1)),
        "turning_track_fraction": float((r["m_turn_probability"] > 0.5).sum() / max(int(r["n_intruders"].sum()), 1)),
        **({"relax_cost": _stat(r["p_cost"].astype(float)),
            "relax_violation": _stat(r["p_violation"].astype(float)),
            "relax_violation_free_fraction": float(np.mean(r["p_violation"] <= 1e-6)),
            "replans": _stat(r["p_replans"].astype(float))} if "p_cost" in r else {}),
        **({"scenarios_with_oracle_nmac": int((r["p_oracle_nmac"] > 0).sum()),
            "scenarios_with_avoidable_nmac": int(((r["m_nmac"] > 0) & (r["p_oracle_nmac"] == 0)).sum())}
           if "p_oracle_nmac" in r else {}),
        **weighted,
    }


def _weighted_rows(t, w: dict, planner: str) -> None:
    """The weighted estimates' rows of the eval table (value [95 % bootstrap interval])."""
    def cell(e, scale=1.0, fmt="{:.3g}"):
        if e["value"] is None:
            return "- (no reference event)"
        return f"{fmt.format(scale * e['value'])} [{fmt.format(scale * e['low'])}, {fmt.format(scale * e['high'])}]"

    t.add_row("weighted: the rates of random encounters (the counts above are of the proposal, close ones "
              "oversampled)", "")
    t.add_row("weighted P(NMAC) %: planner / straight",
              f"{cell(w['p_nmac'], 100)} / {cell(w['p_nmac_straight'], 100)}")
    t.add_row("weighted P(LoWC) %: planner / straight",
              f"{cell(w['p_well_clear_loss'], 100)} / {cell(w['p_well_clear_loss_straight'], 100)}")
    t.add_row(f"risk ratio: NMAC {planner} / straight (95 % bootstrap)", cell(w["risk_ratio"]))
    t.add_row("loss-of-well-clear ratio", cell(w["well_clear_loss_ratio"]))
    t.add_row("induced NMACs (weighted %, NMAC with the planner only)", cell(w["p_induced_nmac"], 100))
    t.add_row("encounters paired / effective sample size",
              f"{w['paired']} of {w['encounters']} / {w['effective_sample_size']:.0f}")


def loop_of(planner) -> str:
    """Which loop the planner flew, in words: open, or closed and how often it re-planned."""
    if planner.name == "straight":
        return "no plan: straight to the goal"
    if planner.replan:  # an oracle is always a closed loop
        truth = ", the true intruder paths" if planner.oracle else ""
        return f"closed loop: re-planned every {planner.replan:g} s{truth}"
    return "open loop: one plan at step 0"


def print_summary(s: dict, console) -> None:
    from rich.table import Table

    t = Table(title=f"uavjax eval: {s['n_scenarios']} {s['scenario_family']} scenarios, planner {s['planner']} "
                    f"({s['loop']})")
    t.add_column("metric")
    t.add_column("value", justify="right")
    pct = lambda a, b: f"{a} ({100 * a / b:.1f} %)" if b else str(a)
    n = s["n_scenarios"]
    t.add_row("UAVs / intruders", f"{s['uavs']} / {s['intruders']}")
    t.add_row("NMAC events", f"{s['nmac_events']} in {pct(s['scenarios_with_nmac'], n)} scenarios")
    if "scenarios_with_avoidable_nmac" in s:
        t.add_row("  avoidable: the oracle avoided them", pct(s["scenarios_with_avoidable_nmac"], s["scenarios_with_nmac"]))
        t.add_row("  the oracle's own NMAC scenarios", pct(s["scenarios_with_oracle_nmac"], n))
    t.add_row("loss of well clear events",
              f"{s['well_clear_loss_events']} in {pct(s['scenarios_with_well_clear_loss'], n)} scenarios")
    sep = s["min_horizontal_separation_m"]
    if sep:
        t.add_row("min horizontal separation p5 / median", f"{sep['p5']:.0f} m / {sep['median']:.0f} m")
    t.add_row("UAV-box incursions", pct(s["box_incursions"], s["uav_box_pairs"]))
    t.add_row("UAV-pop-up incursions", pct(s["popup_incursions"], s["uav_popup_pairs"]))
    t.add_row("  revealed too late: inside the braking distance",
              pct(s["late_popup_incursions"], s["popup_incursions"]))
    t.add_row("UAVs arrived", f"{100 * s['arrived_fraction']:.1f} %")
    for h in (10, 30):
        kalman, last = s[f"track_rmse_{h}s_m"], s[f"extrapolation_rmse_{h}s_m"]
        if kalman:
            t.add_row(f"tracking RMSE at {h} s (last report extrapolated)",
                      f"{kalman['mean']:.1f} m ({last['mean']:.1f} m)")
    t.add_row("reports rejected by the gate per track", f"{s['rejected_reports_per_track']:.2f}")
    if s.get("turning_track_fraction"):
        t.add_row("tracks the IMM saw turning (turn modes > 0.5 on average)", f"{100 * s['turning_track_fraction']:.1f} %")
    if "weighted" in s:
        _weighted_rows(t, s["weighted"], s["planner"])
    replay = s.get("replay")
    if replay:
        from ..sim.replay import left_out

        why = left_out(replay)
        t.add_row(f"recorded flights usable ({replay['placement']})",
                  f"{replay['usable']} of {replay['tracks']}" + (f" ({why})" if why else ""))
        if "format" in replay:  # runs written before flights and formats say neither
            t.add_row("  recording", f"{replay['format']}, {replay['aircraft']:,} aircraft, "
                                     f"{replay['span_s'] / 86400:.3g} days")
        t.add_row("  stale reports dropped", f"{replay['stale_reports']:,}")
    c = s.get("certification")
    if c:
        v = c["verdicts"]
        t.add_row(f"certified plans ({c['path']} SCIP)", f"{v['certified']} of {c['n']} ({100 * c['certified_fraction']:.1f} %)")
        t.add_row("  suboptimal / violated / undecided / failed",
                  f"{v['suboptimal']} / {v['violated']} / {v['undecided']} / {v['failed']}"
                  + (f" ({v['infeasible']} problem(s) infeasible)" if v["infeasible"] else ""))
        t.add_row("  repaired plans exactly feasible", f"{c['repaired_feasible']} of {c['n']}")
        if c["median_gap"] is not None:
            t.add_row("  gap to SCIP's bound median / max", f"{c['median_gap']:.2%} / {c['max_gap']:.2%}")
        if c["median_time_s"] is not None:
            t.add_row("  time per plan median", f"{c['median_time_s']:.2f} s")
    timing = s.get("timing", {})
    if timing.get("scenarios_per_s"):
        t.add_row("throughput (compile)", f"{timing['scenarios_per_s']:,.0f} scenarios/s ({timing['compile_s']:.1f} s)")
    console.print(t)
