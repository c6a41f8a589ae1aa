"""The two planners that decide one move at a time: the potential field with virtual
obstacles (thesis 2.10-2.14, Alg. 8) and the multi-step look-ahead roll-out (MSLAP, §2.5).

Potential field. P = P0 + Pg on every cell: the goal's attraction Pg = C·‖x - x_goal‖
(2.13) and the obstacles' repulsion P0 = max_i p_max / (1 + g_i) (2.11, 2.14), where g_i
(2.12) is, for a rectangular obstacle, twice the L1 distance from the cell to it. The max
over obstacles of a decreasing function of g_i is that function of the smallest, so P0 =
p_max / (1 + 2 d1) with d1 the L1 distance to the nearest obstacle cell: exact for any
union of rectangles, and what we use for any map. The map's boundary (2.10) repels the
same way: the outside counts as obstacle. Distances are in `unit` cells (the layouts'
refinement factor), so a refined layout has the same field. The vehicle moves to its
lowest neighbour (Alg. 8); at a local minimum (no neighbour lower) or on a second visit,
the cell becomes a virtual obstacle: its potential is raised above its lowest
neighbour's (by one unit), and the vehicle moves on there. The basin fills until the
field leads out (on a finite grid it always does: this is LRTA*'s update, which is
complete); without virtual obstacles the vehicle stops at the first local minimum. The
path reported is the walk with its loops cut.

MSLAP. The roll-out of Bertsekas (b = 3): for each move from the current cell B, the
greedy base heuristic (go to the neighbour nearest the goal) continues for b - 1 more
moves; the move whose roll-out ends cheapest (moves made + straight-line distance left)
is taken, from the information at B only. Cells visited are not entered again; with no
way on, the vehicle backs up one cell (a dead end is never a fixed point), which is what
gets it out of traps, slowly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from scipy.ndimage import distance_transform_cdt

from verify.grid import GridProblem

from .paths import GridPath, without_loops
from .search import _DC, _DR

SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class FieldConfig:
    """p_max: the obstacles' peak potential (2.11); attraction: C of (2.13); unit: cells per
    distance unit; virtual: virtual obstacles against local minima (Alg. 8); max_moves:
    per cell of the grid, before giving up."""

    p_max: float = 10.0
    attraction: float = 0.5
    unit: float = 1.0
    virtual: bool = True
    max_moves: float = 20.0


def potential(problem: GridProblem, cfg: FieldConfig) -> np.ndarray:
    """(rows, cols) P = P0 + Pg (2.11-2.14); +inf on obstacles."""
    free = problem.free
    padded = np.pad(free, 1, constant_values=False)  # the boundary repels like an obstacle (2.10)
    d1 = distance_transform_cdt(padded, metric="taxicab")[1:-1, 1:-1] / cfg.unit
    r, c = np.indices(free.shape)
    goal = np.hypot(r - problem.goal[0], c - problem.goal[1]) / cfg.unit
    p = cfg.p_max / (1.0 + 2.0 * d1) + cfg.attraction * goal
    return np.where(free, p, np.inf)


@numba.njit(cache=True)
def _allowed(free, ur, uc, k, octile):
    rows, cols = free.shape
    vr, vc = ur + _DR[k], uc + _DC[k]
    if vr < 0 or vr >= rows or vc < 0 or vc >= cols or not free[vr, vc]:
        return False
    if octile and _DR[k] != 0 and _DC[k] != 0 and not (free[vr, uc] and free[ur, vc]):
        return False
    return True


@numba.njit(cache=True)
def _field_walk(free, p, start, goal, octile, virtual, max_moves):
    """(walk cells (n,), n, status: 0 reached, 1 stuck, 2 out of moves)."""
    cols = free.shape[1]
    p = p.copy()
    seen = np.zeros(free.size, np.int32)
    walk = np.empty(max_moves + 1, np.int64)
    walk[0], n, u = start, 1, start
    seen[start] = 1
    while u != goal:
        if n > max_moves:
            return walk, n, 2
        ur, uc = u // cols, u % cols
        best, nxt = np.inf, -1
        for k in range(8):
            if _allowed(free, ur, uc, k, octile):
                v = (ur + _DR[k]) * cols + uc + _DC[k]
                if p[v] < best:
                    best, nxt = p[v], v
        if nxt < 0:
            return walk, n, 1
        if best >= p[u] or seen[u] > 1:  # a local minimum, or going round: a virtual obstacle
            if not virtual:
                return walk, n, 1
            p[u] = max(p[u], best + 1.0)  # raised above its lowest neighbour: the basin fills
        u = nxt
        seen[u] += 1
        walk[n] = u
        n += 1
    return walk, n, 0


def potential_field(problem: GridProblem, cfg: FieldConfig = FieldConfig()) -> GridPath:
    """Alg. 8 (module docstring)."""
    rows, cols = problem.free.shape
    p = potential(problem, cfg)
    max_moves = int(cfg.max_moves * rows * cols)
    walk, n, status = _field_walk(problem.free, p.ravel(), problem.start[0] * cols + problem.start[1],
                                  problem.goal[0] * cols + problem.goal[1], problem.moves == "octile", cfg.virtual,
                                  max_moves)
    walk = walk[:n]
    info = {"walk_moves": int(n - 1)}
    if status == 1:
        where = (int(walk[-1] // cols), int(walk[-1] % cols))
        return GridPath.failed(f"stuck in a local minimum at {where}" + ("" if cfg.virtual else
                                                                          " (no virtual obstacles)"), **info)
    if status == 2:
        return GridPath.failed(f"no goal after {max_moves:,} moves", **info)
    cells = without_loops(np.stack([walk // cols, walk % cols], axis=1))
    return GridPath(cells, info=info)


@dataclass(frozen=True)
class RolloutConfig:
    """lookahead: b, moves per roll-out (the thesis's 3); max_moves: per cell of the grid."""

    lookahead: int = 3
    max_moves: float = 4.0


@numba.njit(cache=True)
def _rollout_walk(free, start, goal, octile, b, max_moves):
    rows, cols = free.shape
    gr, gc = goal // cols, goal % cols
    visited = np.zeros(free.size, np.bool_)
    stack = np.empty(free.size + 1, np.int64)  # the path so far: backing up pops it
    stack[0], depth, u, moves = start, 1, start, 0
    visited[start] = True
    while u != goal:
        if moves > max_moves:
            return stack, depth, moves, 2
        moves += 1
        ur, uc = u // cols, u % cols
        best, nxt = np.inf, -1
        for k in range(8):
            if not _allowed(free, ur, uc, k, octile):
                continue
            v = (ur + _DR[k]) * cols + uc + _DC[k]
            if visited[v]:
                continue
            cost = SQRT2 if (octile and _DR[k] != 0 and _DC[k] != 0) else 1.0
            w = v
            for _ in range(b - 1):  # the greedy base heuristic from v, b - 1 moves
                if w == goal:
                    break
                wr, wc = w // cols, w % cols
                near, step, step_cost = np.inf, -1, 0.0
                for j in range(8):
                    if _allowed(free, wr, wc, j, octile):
                        x = (wr + _DR[j]) * cols + wc + _DC[j]
                        dist = math.hypot(x // cols - gr, x % cols - gc)
                        if not visited[x] and x != u and dist < near:
                            near, step = dist, x
                            step_cost = SQRT2 if (octile and _DR[j] != 0 and _DC[j] != 0) else 1.0
                if step < 0:
                    cost += 1e6  # the roll-out runs into a dead end
                    break
                w, cost = step, cost + step_cost
            cost += math.hypot(w // cols - gr, w % cols - gc)
            if cost < best:
                best, nxt = cost, v
        if nxt < 0:  # no unvisited way on: back up
            depth -= 1
            if depth == 0:
                return stack, 0, moves, 1
            u = stack[depth - 1]
            continue
        u = nxt
        visited[u] = True
        stack[depth] = u
        depth += 1
    return stack, depth, moves, 0


def mslap(problem: GridProblem, cfg: RolloutConfig = RolloutConfig()) -> GridPath:
    """MSLAP (module docstring)."""
    rows, cols = problem.free.shape
    max_moves = int(cfg.max_moves * rows * cols)
    stack, depth, moves, status = _rollout_walk(problem.free, problem.start[0] * cols + problem.start[1],
                                                problem.goal[0] * cols + problem.goal[1], problem.moves == "octile",
                                                cfg.lookahead, max_moves)
    info = {"moves_made": int(moves)}
    if status == 1:
        return GridPath.failed("every way from the start is a dead end", **info)
    if status == 2:
        return GridPath.failed(f"no goal after {max_moves:,} moves", **info)
    cells = stack[:depth]
    return GridPath(np.stack([cells // cols, cells % cols], axis=1), info=info)
