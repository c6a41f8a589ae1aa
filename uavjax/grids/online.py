"""The Bayesian online grid planner (thesis Alg. 11, chapter 4).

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
from scipy.sparse.csgraph import floyd_warshall

from verify.grid import GridProblem, certify_path, potentials_from_tree, solve_milp

from ..sim import kalman
from . import maps as grid
from . import risk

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
class OnlineFlight:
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


def _tracker(start, sigma: float):
    """A constant-velocity filter in cells per step, measuring the cell only."""
    return kalman.constant_velocity([start[0], start[1], 0.0, 0.0], np.diag([sigma**2, sigma**2, 1.0, 1.0]), 1.0,
                                    np.diag([0.01, 0.01, 0.05, 0.05]), np.eye(2) * sigma**2, measure_velocity=False)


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


def _known_free(known, popups, revealed, uav, goal, cfg: OnlineConfig):
    """Reveal the pop-ups within `reveal` cells of the UAV (they join `known`); the free
    cells: everything off the known obstacles grown by the margin, the UAV's and the goal's
    own cells always. Returns (known, free)."""
    for k, (cells, _) in enumerate(popups):
        near = np.argwhere(cells)
        if not revealed[k] and near.size and np.min(np.max(np.abs(near - uav), axis=1)) <= cfg.reveal:
            revealed[k] = True
            known = known | cells
    free = ~np.asarray(_inflate(jnp.asarray(known), cfg.margin))
    free[uav] = free[goal] = True
    return known, free


def _report_and_predict(trackers, truth, sigma: float, rng):
    """One noisy ADS-B cell report per intruder into its filter, then the one-step prediction:
    means and standard deviations (N, 2) cells of the intruders' next cells."""
    means, stds = [], []
    for kf, cell in zip(trackers, truth):
        kf.update(cell + rng.normal(0.0, sigma, 2))
        kf.predict()
        means.append(kf.x[:2].copy())
        stds.append(np.sqrt(np.maximum(np.diag(kf.P)[:2], 1e-6)))
    return np.array(means).reshape(-1, 2), np.array(stds).reshape(-1, 2)


def _window(free, total, uav, goal, cfg: OnlineConfig):
    """The window φ around the UAV: its origin (r0, c0), the UAV's cell in it, its free cells
    reachable from the UAV, their weights, and the local goal (the goal when it lies in φ,
    else φ's lowest-weight cell)."""
    shape, w = free.shape, cfg.risk.window
    r0, r1 = max(uav[0] - w, 0), min(uav[0] + w, shape[0] - 1)
    c0, c1 = max(uav[1] - w, 0), min(uav[1] + w, shape[1] - 1)
    here = (uav[0] - r0, uav[1] - c0)
    win_free = free[r0 : r1 + 1, c0 : c1 + 1] & np.isfinite(total[r0 : r1 + 1, c0 : c1 + 1])
    win_free[here] = True
    win_free &= np.isfinite(_value_iteration(win_free, np.zeros(win_free.shape), here))  # reachable in φ
    win_w = np.where(win_free, total[r0 : r1 + 1, c0 : c1 + 1], 0.0)
    inside = r0 <= goal[0] <= r1 and c0 <= goal[1] <= c1 and win_free[goal[0] - r0, goal[1] - c0]
    local = (goal[0] - r0, goal[1] - c0) if inside else tuple(
        int(x) for x in np.unravel_index(np.argmin(np.where(win_free, win_w, np.inf)), win_w.shape))
    return (r0, c0), here, win_free, win_w, local


def _next_cell(win_free, win_w, here, local, fine: bool, cfg: OnlineConfig):
    """The window's optimal path and the UAV's next cell in window coordinates; with `fine`
    (Alg. 10) the path is solved on the window refined 2x and one coarse cell of it flown.
    Returns (next cell, solve time s, certified optimal or None when not checked)."""
    if fine:
        w_free = np.repeat(np.repeat(win_free, 2, 0), 2, 1)
        w_w = np.asarray(risk.refine(jnp.asarray(win_w), local, cfg.risk.rho))
        start, goal = (2 * here[0], 2 * here[1]), (2 * local[0] + 1, 2 * local[1] + 1)
    else:
        w_free, w_w, start, goal = win_free, win_w, here, local
    t0 = time.perf_counter()
    path = solve_window(w_free, w_w, start, goal, cfg.method)
    seconds = time.perf_counter() - t0
    certified = certify_window(w_free, w_w, path, goal) if cfg.certify else None
    if fine:
        nxt = next((c for c in (tuple(c) for c in path // 2) if c != here), local)
    else:
        nxt = tuple(path[1]) if len(path) > 1 else here
    return nxt, seconds, certified


def fly_online(scenario: GridScenario, cfg: OnlineConfig, seed: int = 0) -> OnlineFlight:
    """Alg. 11 on one scenario (module docstring): sense, weigh, pick the window's local
    goal, plan the window, move one cell; until the goal or `max_steps`."""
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
        known, free = _known_free(known, popups, revealed, uav, goal, cfg)
        means, stds = _report_and_predict(trackers, truth, cfg.report_sigma, rng)
        distance = _dbvf(jnp.asarray(free), jnp.asarray(goal))
        w = weights_fn(distance, jnp.asarray(uav), jnp.asarray(means), jnp.asarray(stds))
        total, sigma = np.asarray(w.total, float), float(w.sigma)
        (r0, c0), here, win_free, win_w, local = _window(free, total, uav, goal, cfg)
        fine = sigma > cfg.risk.sigma_min
        refined.append(fine)
        nxt, seconds, certified = _next_cell(win_free, win_w, here, local, fine, cfg)
        plan_s.append(seconds)
        uncertified += certified is False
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
    return OnlineFlight(scenario.name, cfg.method, np.array(path), uav == goal, plan_s, refined, uncertified,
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
