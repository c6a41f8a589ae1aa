"""Thesis chapter 3: formations flying through fixed obstacles and intruders, Method 1
(the whole airspace every step) against Method 2 (the fast-dynamic finite horizon).

`mission(formation, scenario)`: the thesis gives no coordinates, so the layout is ours
(docs/models.md): a team of C UAVs (linear, triangle or trapezoid formation, 40 m
spacing) flies 1,200 m east at 20 m/s initially (v_max 35 m/s, f_max/m = 10 m/s²,
dt = 1 s, 10 m safety margin), past two fixed boxes beside its route, while one intruder
crosses its route from the north at 40 m/s, a second one later from the south; both are
first seen (800 m ADS-B range) after take-off. (`intruders="head_on"`: one along the route
instead: the thesis's Q2 = 16 then makes a cube about as large as the route.) Scenario 1
releases the formation while a collision is sensed, scenario 2 holds it throughout.
`run_chapter3` flies every formation x scenario x method and writes the table and figures.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import jax
import numpy as np

import verify

from ..plan.horizon import METHODS, HorizonConfig, Mission, MissionFlight, fly_missions
from ..plan.smoothing import positions, smooth
from ..records import write_csv
from ..sim.scenario import formation_offsets

FORMATIONS = ("linear", "triangle", "trapezoid")
SCENARIOS = (1, 2)


def mission(formation: str, scenario: int, n_uavs: int = 3, horizon: int = 50, intruders: str = "crossing"):
    """One chapter-3 mission (module docstring). intruders: "crossing" (the study's two),
    "head_on" or "none"."""
    if formation not in FORMATIONS:
        raise ValueError(f"formation: must be one of {FORMATIONS}, got {formation!r}")
    if scenario not in SCENARIOS:
        raise ValueError(f"scenario: must be 1 or 2, got {scenario!r}")
    if not 3 <= n_uavs <= 5:
        raise ValueError(f"n_uavs: must lie in [3, 5], got {n_uavs}")
    if intruders not in ("crossing", "head_on", "none"):
        raise ValueError(f"intruders: must be 'crossing', 'head_on' or 'none', got {intruders!r}")
    offsets = formation_offsets(formation, n_uavs, 40.0)  # (along, cross); along = +x, cross = +y
    offsets = offsets - offsets[0]
    leader_start, leader_goal = np.array([100.0, 500.0]), np.array([1300.0, 500.0])
    v_max, f_max, mass, dt = 35.0, 20.0, 2.0, 1.0
    vehicles = tuple(
        verify.Vehicle(initial_state=np.concatenate([leader_start + o, [20.0, 0.0]]), goal=leader_goal + o,
                       mass=mass, v_max=v_max, f_max=f_max, goal_tolerance=5.0, waypoints=np.zeros((0, 2)))
        for o in offsets)
    lo, hi = offsets.min(0), offsets.max(0)
    boxes = (verify.Box(np.array([450.0, 500 + hi[1] + 40]), np.array([600.0, 650 + hi[1]])),
             verify.Box(np.array([850.0, 360 + lo[1]]), np.array([1000.0, 500 + lo[1] - 40])))
    t = np.arange(horizon + 1)[:, None]
    middle = 500 + (lo[1] + hi[1]) / 2
    paths = []
    if intruders == "crossing":  # 40 m/s from the north over the route at x = 650 around t = 16 s,
        # then from the south at x = 1,070 around t = 28 s; both first seen after take-off
        paths.append(np.array([650.0, middle + 40 * 16]) + t * np.array([0.0, -40.0]))
        paths.append(np.array([1070.0, middle - 40 * 28]) + t * np.array([0.0, 40.0]))
    if intruders == "head_on":  # 30 m/s along the route from the east, meeting the team around t = 24 s
        paths.append(np.array([100.0 + 35 * 24 + 30 * 24, middle]) + t * np.array([-30.0, 0.0]))
    problem = verify.Problem(
        dim=2, dt=dt, horizon=horizon, position_min=np.array([0.0, 0.0]), position_max=np.array([1500.0, 1000.0]),
        vehicles=vehicles, static_boxes=boxes, vehicle_separation=10.0,
        corner_margin=v_max * dt / 2 * math.sin(math.radians(45)),
        fuel_weight=1.0 / (2 * horizon * math.sqrt(2) * f_max),
        formation=verify.Formation(offsets, "fixed", 1.0))
    name = f"{formation}-s{scenario}"
    return Mission(name, problem, np.array(paths).reshape(len(paths), horizon + 1, 2), hold_formation=scenario == 2)


@dataclass(frozen=True)
class Chapter3Config:
    """`horizon.*` of `uavjax eval +experiment=ch3_formations`: the formations, scenarios
    and methods to fly, the team size, the separation minimum that counts a loss of
    separation against the TRUE intruder paths (min_separation m, on the smoothed path),
    and the loop's settings."""

    formations: tuple[str, ...] = FORMATIONS
    scenarios: tuple[int, ...] = SCENARIOS
    methods: tuple[str, ...] = METHODS
    n_uavs: int = 3
    min_separation: float = 75.0
    loop: HorizonConfig = field(default_factory=HorizonConfig)

    def __post_init__(self):
        for f in self.formations:
            if f not in FORMATIONS:
                raise ValueError(f"horizon.formations: each one of {FORMATIONS}, got {f!r}")
        for k in self.scenarios:
            if k not in SCENARIOS:
                raise ValueError(f"horizon.scenarios: each 1 or 2, got {k!r}")
        for m in self.methods:
            if m not in METHODS:
                raise ValueError(f"horizon.methods: each one of {METHODS}, got {m!r}")
        if not 3 <= self.n_uavs <= 5:
            raise ValueError(f"horizon.n_uavs: must lie in [3, 5], got {self.n_uavs}")
        if not self.min_separation > 0:
            raise ValueError(f"horizon.min_separation: must be > 0 m, got {self.min_separation}")


PER_STEP = 10  # samples per step of the smoothed path for the separation metrics


@jax.jit
def _smoothed(waypoints, dt, a_max):
    paths = jax.vmap(smooth, in_axes=(0, None, 0))(waypoints, dt, a_max)
    return jax.vmap(positions, in_axes=(0, None))(paths, PER_STEP), paths.capped.sum()


def flown(mission: Mission, flight: MissionFlight) -> tuple[np.ndarray, int]:
    """The smoothed paths (C, T·PER_STEP + 1, dim) m that the metrics report as flown, and
    how many corners the smoother could not bring within the curvature limit."""
    p = mission.problem
    a_max = np.array([v.f_max / v.mass for v in p.vehicles])
    path, capped = _smoothed(flight.states[:, :, : p.dim], p.dt, a_max)
    return np.asarray(path), int(capped)


def score(mission: Mission, flight: MissionFlight, min_separation: float) -> dict:
    """One flight's row: cost (Σ arrival + fuel weight · Σ|f|, 3.1-3.2), arrival per UAV,
    the closest approach to every TRUE intruder path and between UAVs on the smoothed path,
    losses of separation (UAV-intruder pairs closer than `min_separation`), compute."""
    p = mission.problem
    dim, T = p.dim, p.horizon
    pos = flight.states[:, :, :dim]
    arrival = [int(a) for a in verify.arrival_steps(p, flight.states)]
    fuel = float(np.abs(flight.controls).sum())
    path, capped = flown(mission, flight)
    s = np.arange(T * PER_STEP + 1) / PER_STEP
    k = np.minimum(s.astype(int), T - 1)
    truth = mission.intruders[:, k] + (s - k)[None, :, None] * (mission.intruders[:, k + 1] - mission.intruders[:, k])
    to_intruders = np.linalg.norm(path[:, None] - truth[None], axis=-1).min(-1) if len(truth) else np.zeros((len(pos), 0))
    pairs = [np.linalg.norm(path[i] - path[j], axis=-1).min() for i in range(len(pos)) for j in range(i + 1, len(pos))]
    return {
        "mission": mission.name, "method": flight.method,
        "cost": None if min(arrival) < 0 else sum(arrival) + p.fuel_weight * fuel,
        "arrival_steps": arrival, "fuel_n": fuel,
        "min_separation_intruder_m": float(to_intruders.min()) if to_intruders.size else None,
        "los_count": int((to_intruders < min_separation).sum()),
        "min_separation_uav_m": float(min(pairs)) if pairs else None,
        "planning_s": float(np.sum(flight.plan_s)), "planned_steps": int(np.sum(flight.planned)),
        "horizon_steps": int(np.sum(flight.horizon)), "released_steps": int(np.sum(flight.released)),
        "uncertified": sum(1 for x in flight.certified if x is False),
        "failed": len(flight.failures), "failures": flight.failures,
        "max_gap": max((g for g in flight.gap if not math.isnan(g)), default=None), "smoothing_capped": capped,
    }


def run_chapter3(study: Chapter3Config, out_dir, seed: int = 0, progress: bool = True, plot: bool = True) -> dict:
    """Fly every formation x scenario x method; one JSON per flight in flights/ (a rerun
    reuses them), `ch3.csv`, `ch3.json` (the side-by-side table), the figures."""
    from rich.progress import Progress

    out_dir = Path(out_dir)
    (out_dir / "flights").mkdir(parents=True, exist_ok=True)
    jobs = [(mission(f, k, study.n_uavs), m) for f in study.formations for k in study.scenarios for m in study.methods]
    saved = {}
    for one, m in jobs:
        path = out_dir / "flights" / f"{one.name}-{m}.json"
        if path.exists():
            saved[one.name, m] = json.loads(path.read_text())
    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task("chapter-3 flights", total=len(jobs), completed=len(saved))
        for m in study.methods:
            todo = [one for one, method in jobs if method == m and (one.name, m) not in saved]
            cfg = dataclasses.replace(study.loop, method=m)
            # the relaxation plans every mission's step in one batch; SCIP one flight at a
            # time, each saved as soon as it is flown
            groups = [todo] if cfg.planner == "relax" and todo else [[one] for one in todo]
            warmed = set()  # the relaxation's shapes compiled so far (not planning time)
            for group in groups:
                bar.update(task, description=f"chapter-3 flights: {', '.join(g.name for g in group)} {m}")
                for one, flight in zip(group, fly_missions(group, cfg, [seed] * len(group), warmed)):
                    saved[one.name, m] = {"row": score(one, flight, study.min_separation), "flight": flight.to_dict()}
                    verify.write_json_atomic(out_dir / "flights" / f"{one.name}-{m}.json", saved[one.name, m])
                    bar.advance(task)
    rows = [saved[one.name, m]["row"] for one, m in jobs]
    flights = {(one.name, m): (one, MissionFlight.from_dict(saved[one.name, m]["flight"])) for one, m in jobs}
    table = _table(study, rows)
    write_csv(out_dir / "ch3.csv", rows)
    summary = {"study": dataclasses.asdict(study), "seed": seed, "table": table, "totals": _totals(rows)}
    verify.write_json_atomic(out_dir / "ch3.json", summary)
    _print(table, summary["totals"])
    if plot:
        horizon_figures(out_dir, study, flights)
    return summary


def _table(study: Chapter3Config, rows: list[dict]) -> list[dict]:
    table = []
    for f in study.formations:
        for k in study.scenarios:
            name = f"{f}-s{k}"
            by = {r["method"]: r for r in rows if r["mission"] == name}
            entry = {"mission": name}
            for m, r in by.items():
                for key in ("cost", "planning_s", "planned_steps", "min_separation_intruder_m", "min_separation_uav_m",
                            "los_count", "uncertified"):
                    entry[f"{key}_{m}"] = r[key]
                entry[f"arrival_{m}"] = max(r["arrival_steps"])
            if "dynamic" in by and "fixed" in by:
                entry["time_ratio"] = by["fixed"]["planning_s"] / max(by["dynamic"]["planning_s"], 1e-9)
                a, b = by["dynamic"]["cost"], by["fixed"]["cost"]
                entry["cost_increase"] = None if a is None or b is None else (a - b) / b
            table.append(entry)
    return table


def _totals(rows: list[dict]) -> dict:
    """Over all missions: Method 1 / Method 2 planning time, the total cost increase of
    Method 2, losses of separation and uncertified plans of either method."""
    out = {"los_count": sum(r["los_count"] for r in rows), "uncertified": sum(r["uncertified"] for r in rows),
           "failed": sum(r["failed"] for r in rows)}
    by = {m: [r for r in rows if r["method"] == m] for m in METHODS}
    if all(by.values()):
        out["planning_s_fixed"] = sum(r["planning_s"] for r in by["fixed"])
        out["planning_s_dynamic"] = sum(r["planning_s"] for r in by["dynamic"])
        out["ratio"] = out["planning_s_fixed"] / max(out["planning_s_dynamic"], 1e-9)
        costs = [(r["cost"], s["cost"]) for r in by["dynamic"] for s in by["fixed"] if s["mission"] == r["mission"]]
        if costs and all(a is not None and b is not None for a, b in costs):
            out["cost_increase"] = sum(a for a, _ in costs) / sum(b for _, b in costs) - 1
            out["worst_cost_increase"] = max(a / b - 1 for a, b in costs)
    return out


def _print(table: list[dict], totals: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    def fmt(x, spec):
        return "-" if x is None else format(x, spec)

    t = Table(title="chapter 3: Method 1 (fixed horizon) vs Method 2 (fast-dynamic finite horizon)")
    for col in ("mission", "cost M1", "cost M2", "planning s M1", "planning s M2", "ratio", "min sep IA m M1/M2",
                "min sep UAV m M1/M2", "LOS", "uncertified"):
        t.add_column(col, justify="right")
    for r in table:
        g = r.get
        t.add_row(r["mission"], fmt(g("cost_fixed"), ".2f"), fmt(g("cost_dynamic"), ".2f"), fmt(g("planning_s_fixed"), ".1f"),
                  fmt(g("planning_s_dynamic"), ".1f"), fmt(g("time_ratio"), ".1f"),
                  f"{fmt(g('min_separation_intruder_m_fixed'), '.0f')}/{fmt(g('min_separation_intruder_m_dynamic'), '.0f')}",
                  f"{fmt(g('min_separation_uav_m_fixed'), '.0f')}/{fmt(g('min_separation_uav_m_dynamic'), '.0f')}",
                  str((g("los_count_fixed") or 0) + (g("los_count_dynamic") or 0)),
                  str((g("uncertified_fixed") or 0) + (g("uncertified_dynamic") or 0)))
    Console().print(t)
    Console().print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in totals.items()))


def horizon_figures(out_dir: Path, study, flights: dict) -> None:
    """The chapter-3 figures: per mission, the smoothed paths of Method 2 (a) and Method 1
    (b) with the fixed boxes and the TRUE intruder paths, positions marked every 10 s (like
    Figs 3-4, 3-5, 3-7, 3-8, 3-10, 3-11); per formation, the planning time per step of both
    methods (like Figs 3-6, 3-9, 3-12)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    titles = {"dynamic": "(a) Method 2: fast-dynamic finite horizon", "fixed": "(b) Method 1: fixed horizon"}
    for f in study.formations:
        for k in study.scenarios:
            name = f"{f}-s{k}"
            runs = [(m, flights[name, m]) for m in study.methods if (name, m) in flights]
            fig, axes = plt.subplots(1, len(runs), figsize=(6.5 * len(runs), 4.6), squeeze=False)
            for ax, (m, (mission, flight)) in zip(axes[0], runs):
                p = mission.problem
                for b in p.static_boxes:
                    ax.add_patch(Rectangle(b.lo[:2], *(b.hi[:2] - b.lo[:2]), color="0.6", alpha=0.7))
                for track in mission.intruders:
                    ax.plot(track[:, 0], track[:, 1], "--", color="tab:red", lw=1)
                    ax.plot(track[::10, 0], track[::10, 1], "^", color="tab:red", ms=4)
                path, _ = flown(mission, flight)
                for c, v in enumerate(p.vehicles):
                    ax.plot(path[c, :, 0], path[c, :, 1], color=f"C{c}", lw=1.4)
                    ax.plot(path[c, :: 10 * PER_STEP, 0], path[c, :: 10 * PER_STEP, 1], "o", color=f"C{c}", ms=3)
                    ax.plot(*v.goal[:2], "x", color=f"C{c}")
                active = [t for t, h in enumerate(flight.horizon) if h]
                if active:
                    lead = flight.states[0, active, :2]
                    ax.plot(lead[:, 0], lead[:, 1], "s", mfc="none", color="k", ms=6, label="finite horizon formed")
                    ax.legend(fontsize=7, loc="lower right")
                ax.set_xlim(p.position_min[0], p.position_max[0])
                ax.set_ylim(p.position_min[1], p.position_max[1])
                ax.set_aspect("equal")
                ax.set_title(f"{name}: {titles[m]}", fontsize=9)
                ax.set_xlabel("east (m)")
                ax.set_ylabel("north (m)")
            fig.tight_layout()
            fig.savefig(Path(out_dir) / f"ch3-{name}.png", dpi=110)
            plt.close(fig)
        fig, ax = plt.subplots(figsize=(7, 3.6))
        for k in study.scenarios:
            for m in study.methods:
                if (f"{f}-s{k}", m) in flights:
                    flight = flights[f"{f}-s{k}", m][1]
                    ax.plot(np.arange(len(flight.plan_s)), flight.plan_s, "-o" if m == "dynamic" else "-", ms=3,
                            label=f"{'Method 2' if m == 'dynamic' else 'Method 1'}, scenario {k}")
        ax.set_xlabel("step")
        ax.set_ylabel("planning time (s)")
        ax.set_title(f"{f} formation: planning time per step")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(Path(out_dir) / f"ch3-time-{f}.png", dpi=110)
        plt.close(fig)
