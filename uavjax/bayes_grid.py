"""The Bayesian online grid planner (thesis Alg. 11, chapter 4) and its three scenarios.

Every step: the intruders' ADS-B reports (true cell + noise) update a Kalman filter per
intruder (filterpy, constant velocity in cell units) whose one-step prediction gives the
next-cell distribution H; pop-ups within `reveal` cells join the known obstacles (grown
by the one-cell margin); the DBVF (`risk.dbvf`, king moves) and the Bayesian weights
(`risk.cell_weights`) give W; the local goal is the lowest-weight cell of the window φ;
if σ(φ) > σ_min the window is refined (Alg. 10); the window's shortest path (arc cost
W_j + 1) is solved by the chosen method — "dp" (value iteration), "floyd" (scipy's
Floyd-Warshall), "milp" (the grid MILP in SCIP) or "dijkstra" — and certified optimal
(`verify.grid.certify_path`); the UAV moves one cell; until it reaches the goal.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.sparse.csgraph import floyd_warshall

from verify.grid import GridProblem, certify_path, potentials_from_tree, solve_milp

from . import grid, risk

METHODS = ("dp", "floyd", "milp", "dijkstra")
KING = tuple((dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0))


@dataclass(frozen=True)
class GridScenario:
    """One chapter-4 scenario on a (rows, cols) grid of unit cells; cells are (row, col).

    obstacles: boxes (r0, c0, r1, c1), inclusive, known from the start; popups: boxes
    revealed when the UAV comes within `OnlineConfig.reveal` cells; intruders: (start
    (row, col), velocity (cells/step)) flown straight."""

    name: str
    shape: tuple = (40, 20)
    start: tuple = (0, 0)
    goal: tuple = (39, 19)
    obstacles: tuple = ()
    popups: tuple = ()
    intruders: tuple = ()


def chapter4(name: str, seed: int | None = None) -> GridScenario:
    """easy: 5 obstacles, one known at (8, 8), four pop-ups; medium: one intruder and a pop-up
    at (13, 13); hard: two intruders and three pop-ups (MODELS §8; the thesis's 1-based
    (x, y) = (col, row) become 0-based (row, col) here). With `seed`, every box and
    intruder moves by up to 2 cells (the randomised variants)."""
    rng = np.random.default_rng(seed)

    def jitter(*cells):
        return tuple(int(x + (rng.integers(-2, 3) if seed is not None else 0)) for x in cells)

    def box(r, c, h=2, w=2):
        r, c = jitter(r, c)
        return (r, c, r + h - 1, c + w - 1)

    def intruder(r, c, dr, dc):
        r, c = jitter(r, c)
        return ((float(r), float(c)), (float(dr), float(dc)))

    if name == "easy":
        return GridScenario("easy", obstacles=(box(7, 7),),
                            popups=(box(14, 11), box(20, 6), box(27, 15), box(33, 10)))
    if name == "medium":
        return GridScenario("medium", obstacles=(box(7, 7),), popups=(box(12, 12),),
                            intruders=(intruder(22, 19, 0.0, -1.0),))
    if name == "hard":
        return GridScenario("hard", obstacles=(box(7, 7),), popups=(box(12, 12), box(22, 5), box(30, 14)),
                            intruders=(intruder(18, 19, 0.0, -1.0), intruder(39, 2, -1.0, 0.5)))
    raise ValueError(f"grid.scenario: one of easy, medium, hard, got {name!r}")


@dataclass(frozen=True)
class OnlineConfig:
    """risk: the weight model; method: the window's solver (METHODS); reveal: cells at which
    pop-ups show; margin: cells around obstacles; report_sigma: ADS-B position noise, cells;
    max_steps; certify: certify every window plan; snapshots: the instants (fractions of the
    flight) whose maps are kept for the figure."""

    risk: risk.RiskConfig = field(default_factory=risk.RiskConfig)
    method: str = "dp"
    reveal: int = 4
    margin: int = 1
    report_sigma: float = 0.3
    max_steps: int = 200
    certify: bool = True
    snapshots: tuple[float, ...] = (0.0, 0.33, 0.66, 1.0)

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"grid.method: must be one of {METHODS}, got {self.method!r}")
        if self.reveal < 0 or self.margin < 0 or self.max_steps < 1:
            raise ValueError("grid.reveal, grid.margin: >= 0 cells; grid.max_steps: >= 1")
        if not self.report_sigma > 0:
            raise ValueError(f"grid.report_sigma: must be > 0 cells, got {self.report_sigma}")


@dataclass
class Flight:
    """One online flight: path (K, 2) cells flown; plan_s per step (the window solve);
    refined per step; uncertified: window plans the certificate did not prove optimal;
    min_separation: the closest Chebyshev distance (cells) to any true intruder cell;
    incursions: steps spent in a (known or pop-up) obstacle; snapshots for the figure."""

    scenario: str
    method: str
    path: np.ndarray
    reached: bool
    plan_s: list
    refined: list
    uncertified: int
    min_separation: float
    incursions: int
    snapshots: list


def _boxes(shape, boxes) -> np.ndarray:
    out = np.zeros(shape, bool)
    for r0, c0, r1, c1 in boxes:
        out[max(r0, 0) : r1 + 1, max(c0, 0) : c1 + 1] = True
    return out


def _tracker(start, sigma: float) -> KalmanFilter:
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.F = np.array([[1, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]], float)
    kf.H = np.array([[1, 0, 0, 0], [0, 1, 0, 0]], float)
    kf.x = np.array([start[0], start[1], 0.0, 0.0])
    kf.P = np.diag([sigma**2, sigma**2, 1.0, 1.0])
    kf.R = np.eye(2) * sigma**2
    kf.Q = np.diag([0.01, 0.01, 0.05, 0.05])
    return kf


def _value_iteration(free, weights, goal):
    """Cost to `goal` by Bellman sweeps V_i = min_j (W_j + 1 + V_j) until nothing changes."""
    rows, cols = free.shape
    v = np.full((rows, cols), np.inf)
    v[goal] = 0.0
    pad_w = np.pad(np.where(free, weights + 1.0, np.inf), 1, constant_values=np.inf)
    while True:
        pv = np.pad(v, 1, constant_values=np.inf)
        best = v.copy()
        for dr, dc in KING:
            best = np.minimum(best, pv[1 + dr : 1 + dr + rows, 1 + dc : 1 + dc + cols]
                              + pad_w[1 + dr : 1 + dr + rows, 1 + dc : 1 + dc + cols])
        best = np.where(free, best, np.inf)
        best[goal] = 0.0
        if np.array_equal(best, v):
            return v
        v = best


def _path_from_values(free, weights, v, start, goal):
    rows, cols = free.shape
    path, cell = [start], start
    while cell != goal and len(path) <= rows * cols:
        options = [(weights[cell[0] + dr, cell[1] + dc] + 1.0 + v[cell[0] + dr, cell[1] + dc], (cell[0] + dr, cell[1] + dc))
                   for dr, dc in KING if 0 <= cell[0] + dr < rows and 0 <= cell[1] + dc < cols
                   and free[cell[0] + dr, cell[1] + dc]]
        cell = min(options)[1]
        path.append(cell)
    return np.array(path)


def solve_window(free: np.ndarray, weights: np.ndarray, start: tuple, goal: tuple, method: str) -> np.ndarray:
    """(K, 2) an optimal path start -> goal on the window (arc cost W_j + 1) by `method`."""
    cols = free.shape[1]
    if method == "dp":
        return _path_from_values(free, weights, _value_iteration(free, weights, goal), start, goal)
    problem = GridProblem(free, start, goal, "king", np.where(free, weights, 0.0))
    if method == "milp":
        return solve_milp(problem)[1]
    if method == "floyd":
        _, pred = floyd_warshall(grid.graph_to_goal(problem), return_predecessors=True)
        successor = np.where(pred[goal[0] * cols + goal[1]] < 0, -1, pred[goal[0] * cols + goal[1]])
    else:
        _, successor = grid.to_goal(problem)
    return grid.follow(successor, start, goal, cols)


def certify_window(free, weights, path, goal) -> bool:
    """The window plan is optimal: exact potentials from a Dijkstra tree toward the goal."""
    problem = GridProblem(free, tuple(path[0]), goal, "king", np.where(free, weights, 0.0))
    _, successor = grid.to_goal(problem)
    return certify_path(problem, path, *potentials_from_tree(problem, successor)).optimal


def fly(scenario: GridScenario, cfg: OnlineConfig, seed: int = 0) -> Flight:
    """Alg. 11 on one scenario (module docstring)."""
    rng = np.random.default_rng(seed)
    shape, goal = scenario.shape, tuple(scenario.goal)
    known = _boxes(shape, scenario.obstacles)
    popups = [(_boxes(shape, [b]), b) for b in scenario.popups]
    revealed = [False] * len(popups)
    every_obstacle = known | _boxes(shape, scenario.popups)
    trackers = [_tracker(s, cfg.report_sigma) for s, _ in scenario.intruders]
    truth = [np.array(s, float) for s, _ in scenario.intruders]
    velocity = [np.array(v, float) for _, v in scenario.intruders]
    uav = tuple(scenario.start)
    path, plan_s, refined, uncertified, incursions = [uav], [], [], 0, 0
    min_sep, frames = math.inf, []
    weights_fn = _weights_fn(cfg.risk, tuple(shape))
    for step in range(cfg.max_steps):
        if uav == goal:
            break
        for k, (cells, _) in enumerate(popups):
            if not revealed[k] and np.argwhere(cells).size and np.min(np.max(np.abs(np.argwhere(cells) - uav), axis=1)) <= cfg.reveal:
                revealed[k] = True
                known = known | cells
        blocked = np.asarray(_inflate(jnp.asarray(known), cfg.margin))
        free = ~blocked
        free[uav] = free[goal] = True
        # intruders: report, track, predict the next cell
        means, stds = [], []
        for k, kf in enumerate(trackers):
            kf.update(truth[k] + rng.normal(0.0, cfg.report_sigma, 2))
            kf.predict()
            means.append(kf.x[:2].copy())
            stds.append(np.sqrt(np.maximum(np.diag(kf.P)[:2], 1e-6)))
        distance = _dbvf(jnp.asarray(free), jnp.asarray(goal))
        w = weights_fn(distance, jnp.asarray(uav), jnp.asarray(np.array(means).reshape(-1, 2)),
                       jnp.asarray(np.array(stds).reshape(-1, 2)))
        total, sigma = np.asarray(w.total, float), float(w.sigma)
        # the window φ and its lowest-weight cell
        r0, r1 = max(uav[0] - cfg.risk.window, 0), min(uav[0] + cfg.risk.window, shape[0] - 1)
        c0, c1 = max(uav[1] - cfg.risk.window, 0), min(uav[1] + cfg.risk.window, shape[1] - 1)
        here = (uav[0] - r0, uav[1] - c0)
        win_free = free[r0 : r1 + 1, c0 : c1 + 1] & np.isfinite(total[r0 : r1 + 1, c0 : c1 + 1])
        win_free[here] = True
        win_free &= np.isfinite(_value_iteration(win_free, np.zeros(win_free.shape), here))  # reachable in φ
        win_w = np.where(win_free, total[r0 : r1 + 1, c0 : c1 + 1], 0.0)
        inside = r0 <= goal[0] <= r1 and c0 <= goal[1] <= c1 and win_free[goal[0] - r0, goal[1] - c0]
        local = (goal[0] - r0, goal[1] - c0) if inside else tuple(
            int(x) for x in np.unravel_index(np.argmin(np.where(win_free, win_w, np.inf)), win_w.shape))
        fine = sigma > cfg.risk.sigma_min
        refined.append(fine)
        t0 = time.perf_counter()
        if fine:  # Alg. 10: solve on the window refined 2x, then fly one coarse cell of it
            f_free = np.repeat(np.repeat(win_free, 2, 0), 2, 1)
            f_w = np.asarray(risk.refine(jnp.asarray(win_w), local, cfg.risk.rho))
            f_start, f_goal = (2 * here[0], 2 * here[1]), (2 * local[0] + 1, 2 * local[1] + 1)
            fine_path = solve_window(f_free, f_w, f_start, f_goal, cfg.method)
            plan_s.append(time.perf_counter() - t0)
            if cfg.certify and not certify_window(f_free, f_w, fine_path, f_goal):
                uncertified += 1
            coarse = [tuple(c) for c in fine_path // 2]
            nxt = next((c for c in coarse if c != here), local)
        else:
            local_path = solve_window(win_free, win_w, here, local, cfg.method)
            plan_s.append(time.perf_counter() - t0)
            if cfg.certify and not certify_window(win_free, win_w, local_path, local):
                uncertified += 1
            nxt = tuple(local_path[1]) if len(local_path) > 1 else here
        frames.append(dict(step=step, uav=uav, weights=total, risk=np.asarray(w.w1 + w.w2 + w.w3), known=known,
                           intruders=[t.copy() for t in truth], path=np.array(path)))
        uav = (nxt[0] + r0, nxt[1] + c0)
        path.append(uav)
        incursions += bool(every_obstacle[uav])
        for k in range(len(truth)):
            truth[k] = truth[k] + velocity[k]
            min_sep = min(min_sep, float(np.max(np.abs(np.round(truth[k]) - np.array(uav)))))
    last = frames[-1] if frames else {"weights": np.zeros(shape), "risk": np.zeros(shape)}
    frames.append(dict(step=len(path) - 1, uav=uav, weights=last["weights"], risk=last["risk"], known=known,
                       intruders=[t.copy() for t in truth], path=np.array(path)))
    keep = sorted({round(f * (len(frames) - 1)) for f in cfg.snapshots})
    return Flight(scenario.name, cfg.method, np.array(path), uav == goal, plan_s, refined, uncertified,
                  min_sep, incursions, [frames[k] for k in keep])


_dbvf = jax.jit(risk.dbvf, static_argnames="moves")
_inflate = jax.jit(risk.inflate, static_argnames="margin")


@functools.lru_cache(maxsize=16)
def _weights_fn(cfg: risk.RiskConfig, shape):
    """Jitted weights of one step: (distance, uav cell, intruder means, stds) -> CellWeights."""

    def weights(distance, uav, means, stds):
        if cfg.distribution == "gaussian":
            h = jax.vmap(lambda m, s: risk.next_cell_gaussian(shape, m, s))(means, stds)
        else:
            h = jax.vmap(lambda m: risk.next_cell_uniform(shape, jnp.round(m).astype(jnp.int32),
                                                          cfg.intruder_reach))(means)
        h = h.reshape(-1, *shape)
        if h.shape[0] == 0:
            h = jnp.zeros((1, *shape))
        return risk.cell_weights(cfg, distance, uav, h)

    return jax.jit(weights)


# ---------------------------------------------------------------- the chapter-4 study


@dataclass(frozen=True)
class StudyConfig:
    """`grid.*` of `uavjax eval +experiment=ch4`: the scenarios, how many randomised
    variants of each (variant 0 is the scenario itself), the window solvers to compare,
    and the online planner's settings."""

    scenarios: tuple[str, ...] = ("easy", "medium", "hard")
    variants: int = 3
    methods: tuple[str, ...] = ("milp", "dp", "floyd")
    online: OnlineConfig = field(default_factory=OnlineConfig)

    def __post_init__(self):
        for name in self.scenarios:
            chapter4(name)
        for m in self.methods:
            if m not in METHODS:
                raise ValueError(f"grid.methods: each one of {METHODS}, got {m!r}")
        if self.variants < 0:
            raise ValueError(f"grid.variants: must be >= 0, got {self.variants}")


def flight_row(f: Flight, variant: int) -> dict:
    steps = len(f.path) - 1
    return {"scenario": f.scenario, "variant": variant, "method": f.method, "steps": steps, "reached": f.reached,
            "planning_s": float(np.sum(f.plan_s)), "per_step_ms": 1e3 * float(np.mean(f.plan_s)) if f.plan_s else 0.0,
            "refined_steps": int(np.sum(f.refined)), "uncertified": f.uncertified,
            "min_separation_cells": None if not math.isfinite(f.min_separation) else f.min_separation,
            "incursions": f.incursions}


def run_study(study: StudyConfig, out_dir, seed: int = 0, progress: bool = True, plot: bool = True) -> dict:
    """Fly every scenario x variant x method; one JSON per flight in flights/ (a rerun
    reuses them), `ch4.csv`, `ch4.json` (the side-by-side table), a figure per scenario."""
    import dataclasses
    import json
    from pathlib import Path

    from rich.console import Console
    from rich.progress import Progress
    from rich.table import Table

    from verify import write_json_atomic

    out_dir = Path(out_dir)
    (out_dir / "flights").mkdir(parents=True, exist_ok=True)
    jobs = [(name, v, m) for name in study.scenarios for v in range(study.variants + 1) for m in study.methods]
    rows = []
    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task("chapter-4 flights", total=len(jobs))
        for name, v, m in jobs:
            path = out_dir / "flights" / f"{name}-{v}-{m}.json"
            if path.exists():
                rows.append(json.loads(path.read_text()))
            else:
                scenario = chapter4(name, None if v == 0 else seed * 1000 + v)
                row = flight_row(fly(scenario, dataclasses.replace(study.online, method=m), seed + v), v)
                write_json_atomic(path, row)
                rows.append(row)
            bar.advance(task)
    table = []
    for name in study.scenarios:
        for m in study.methods:
            mine = [r for r in rows if r["scenario"] == name and r["method"] == m]
            base = next(r for r in mine if r["variant"] == 0)
            table.append({"scenario": name, "method": m, "steps": base["steps"],
                          "planning_s": base["planning_s"], "per_step_ms": base["per_step_ms"],
                          "variants_mean_steps": float(np.mean([r["steps"] for r in mine])),
                          "variants_mean_planning_s": float(np.mean([r["planning_s"] for r in mine])),
                          "reached": all(r["reached"] for r in mine),
                          "uncertified": sum(r["uncertified"] for r in mine),
                          "incursions": sum(r["incursions"] for r in mine),
                          "min_separation_cells": min((r["min_separation_cells"] for r in mine
                                                       if r["min_separation_cells"] is not None), default=None)})
    import csv
    import io

    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    from verify import write_atomic

    write_atomic(out_dir / "ch4.csv", lambda f: f.write(buf.getvalue().encode()))
    summary = {"study": dataclasses.asdict(study), "seed": seed, "table": table}
    write_json_atomic(out_dir / "ch4.json", summary)
    t = Table(title="chapter 4: the Bayesian online grid planner (variant 0; mean over variants)")
    for col in ("scenario", "method", "steps", "planning s", "per step ms", "mean steps", "mean planning s",
                "uncertified", "min sep cells"):
        t.add_column(col, justify="right")
    for r in table:
        t.add_row(r["scenario"], r["method"], str(r["steps"]), f"{r['planning_s']:.3f}", f"{r['per_step_ms']:.2f}",
                  f"{r['variants_mean_steps']:.1f}", f"{r['variants_mean_planning_s']:.3f}", str(r["uncertified"]),
                  "-" if r["min_separation_cells"] is None else f"{r['min_separation_cells']:.0f}")
    Console().print(t)
    if plot:
        from .plots import grid_figure

        for name in study.scenarios:
            method = "dp" if "dp" in study.methods else study.methods[0]
            f = fly(chapter4(name), dataclasses.replace(study.online, method=method, certify=False), seed)
            grid_figure(out_dir / f"ch4-{name}.png", chapter4(name), f)
    return summary
