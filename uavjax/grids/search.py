"""A* (thesis 2.3, f = s + h) and Dijkstra (the standard algorithm: the thesis's pseudo-code
relaxes the wrong way) on grids, compiled with numba: a binary heap over 8,000,000 cells
is a sequential loop, which neither JAX (a scatter per step copies the arrays on the CPU)
nor scipy (no A*) runs fast.

Both use the moves of `verify.grid` (octile: √2 diagonals without corner cutting; king:
unit diagonals) and the heap with lazy deletion: a cell is pushed again when its cost
drops, and a popped cell that is already closed is skipped. A*'s heuristic is the
octile distance (max(dr, dc) for king moves): consistent, so the first time the goal is
popped its cost is optimal.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numba
import numpy as np

from verify.grid import GridProblem

from .paths import GridPath

SQRT2 = math.sqrt(2.0)
_DR = np.array([-1, -1, -1, 0, 0, 1, 1, 1], np.int64)
_DC = np.array([-1, 0, 1, -1, 1, -1, 0, 1], np.int64)


@dataclass(frozen=True)
class SearchConfig:
    """heuristic: A*'s h (octile distance); weight: h multiplied by it (1: optimal)."""

    weight: float = 1.0


@numba.njit(cache=True)
def _push(keys, cells, size, key, cell):
    if size == len(keys):
        keys2, cells2 = np.empty(2 * size), np.empty(2 * size, np.int64)
        keys2[:size], cells2[:size] = keys, cells
        keys, cells = keys2, cells2
    i = size
    keys[i], cells[i] = key, cell
    while i > 0:
        parent = (i - 1) // 2
        if keys[parent] <= keys[i]:
            break
        keys[parent], keys[i] = keys[i], keys[parent]
        cells[parent], cells[i] = cells[i], cells[parent]
        i = parent
    return keys, cells, size + 1


@numba.njit(cache=True)
def _pop(keys, cells, size):
    key, cell = keys[0], cells[0]
    size -= 1
    keys[0], cells[0] = keys[size], cells[size]
    i = 0
    while True:
        small, left, right = i, 2 * i + 1, 2 * i + 2
        if left < size and keys[left] < keys[small]:
            small = left
        if right < size and keys[right] < keys[small]:
            small = right
        if small == i:
            break
        keys[small], keys[i] = keys[i], keys[small]
        cells[small], cells[i] = cells[i], cells[small]
        i = small
    return key, cell, size


@numba.njit(cache=True)
def _search(free, start, goal, octile, weight):
    """(cost to goal or inf, parent (rows*cols,), cells expanded)."""
    rows, cols = free.shape
    n = rows * cols
    cost = np.full(n, np.inf)
    parent = np.full(n, -1, np.int64)
    closed = np.zeros(n, np.bool_)
    keys, cells = np.empty(1024), np.empty(1024, np.int64)
    gr, gc = goal // cols, goal % cols
    diag = SQRT2 if octile else 1.0

    def h(cell):
        dr, dc = abs(cell // cols - gr), abs(cell % cols - gc)
        lo, hi = min(dr, dc), max(dr, dc)
        return weight * ((hi - lo) + diag * lo)

    cost[start] = 0.0
    keys, cells, size = _push(keys, cells, 0, h(start), start)
    expanded = 0
    while size > 0:
        _, u, size = _pop(keys, cells, size)
        if closed[u]:
            continue
        closed[u] = True
        expanded += 1
        if u == goal:
            break
        ur, uc = u // cols, u % cols
        for k in range(8):
            vr, vc = ur + _DR[k], uc + _DC[k]
            if vr < 0 or vr >= rows or vc < 0 or vc >= cols or not free[vr, vc]:
                continue
            diagonal = _DR[k] != 0 and _DC[k] != 0
            if diagonal and octile and not (free[vr, uc] and free[ur, vc]):
                continue
            v = vr * cols + vc
            new = cost[u] + (diag if diagonal else 1.0)
            if new < cost[v]:
                cost[v] = new
                parent[v] = u
                keys, cells, size = _push(keys, cells, size, new + h(v), v)
    return cost[goal], parent, expanded


def _run(problem: GridProblem, weight: float) -> GridPath:
    rows, cols = problem.free.shape
    start = problem.start[0] * cols + problem.start[1]
    goal = problem.goal[0] * cols + problem.goal[1]
    t0 = time.perf_counter()
    cost, parent, expanded = _search(problem.free, start, goal, problem.moves == "octile", weight)
    info = {"expanded": int(expanded), "search_s": time.perf_counter() - t0}
    if not np.isfinite(cost):
        return GridPath.failed("the goal cannot be reached from the start", **info)
    cells, cell = [goal], goal
    while cell != start:
        cell = int(parent[cell])
        cells.append(cell)
    cells = np.array(cells[::-1])
    return GridPath(np.stack([cells // cols, cells % cols], axis=1), info=info)


def astar(problem: GridProblem, cfg: SearchConfig = SearchConfig()) -> GridPath:
    """A* with the octile heuristic (× cfg.weight; 1: optimal)."""
    return _run(problem, cfg.weight)


def dijkstra(problem: GridProblem, cfg: SearchConfig = SearchConfig()) -> GridPath:
    """Dijkstra from the start until the goal is settled (A* with h = 0)."""
    return _run(problem, 0.0)
