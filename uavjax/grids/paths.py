"""What every grid planner of the chapter-2 comparison returns, and the checks of a path.

A planner is one module-level function `plan(problem: verify.grid.GridProblem, cfg) ->
GridPath`. The study checks each path (`check`: connected, every cell free, no corner cut
on octile moves) and measures it exactly (`verify.grid.path_cost`, in Q(√2)) against the
optimum proven by `verify.grid`'s certificate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from verify.grid import STEPS, GridProblem, allowed, path_cost


@dataclass(frozen=True)
class GridPath:
    """cells: (K, 2) row, col from start to goal (None when the planner found none);
    status: found | failed | not_run; reason: why not found; info: the planner's own
    figures (expanded cells, generations, episodes, ...)."""

    cells: np.ndarray | None
    status: str = "found"
    reason: str = ""
    info: dict = field(default_factory=dict)

    @classmethod
    def failed(cls, reason: str, **info) -> "GridPath":
        return cls(None, "failed", reason, info)

    @classmethod
    def not_run(cls, reason: str) -> "GridPath":
        return cls(None, "not_run", reason)


def check(problem: GridProblem, cells) -> str:
    """"" when `cells` is a path from start to goal through free cells by allowed moves,
    else what is wrong with it (the first problem)."""
    cells = np.asarray(cells)
    if cells.ndim != 2 or cells.shape[1] != 2 or len(cells) == 0:
        return f"not a (K, 2) array of cells: shape {cells.shape}"
    if tuple(cells[0]) != problem.start or tuple(cells[-1]) != problem.goal:
        return f"runs {tuple(cells[0])} -> {tuple(cells[-1])}, not start -> goal"
    try:
        path_cost(problem, cells)
    except ValueError as e:
        return str(e)
    return ""


def moves_of(problem: GridProblem) -> list[tuple[tuple[int, int], float, np.ndarray]]:
    """[(step, its length, (rows, cols) where it is allowed)] for the problem's moves."""
    from verify.grid import step_length

    out = []
    for step in STEPS:
        a, b = step_length(step, problem.moves)
        out.append((step, a + b * np.sqrt(2.0), allowed(problem.free, step, problem.moves)))
    return out


def descend(problem: GridProblem, value: np.ndarray) -> GridPath:
    """The path that always takes the move minimising (its length + value of the cell it
    enters): the optimal path when `value` is every cell's exact cost to the goal."""
    rows, cols = problem.free.shape
    moves = moves_of(problem)
    cell, goal, cells = problem.start, problem.goal, [problem.start]
    if not np.isfinite(value[cell]):
        return GridPath.failed("the start has no finite value: the goal cannot be reached")
    while cell != goal and len(cells) <= rows * cols:
        best, nxt = np.inf, None
        for (dr, dc), length, ok in moves:
            if ok[cell]:
                v = length + value[cell[0] + dr, cell[1] + dc]
                if v < best:
                    best, nxt = v, (cell[0] + dr, cell[1] + dc)
        if nxt is None:
            return GridPath.failed(f"no move out of {cell}")
        cell = nxt
        cells.append(cell)
    if cell != goal:
        return GridPath.failed("the descent does not reach the goal (the values are not a distance)")
    return GridPath(np.array(cells))


def without_loops(cells) -> np.ndarray:
    """The walk with every cycle cut out: back at a cell visited before, the loop since is dropped."""
    out, at = [], {}
    for cell in map(tuple, cells):
        if cell in at:
            for dropped in out[at[cell] + 1:]:
                del at[dropped]
            del out[at[cell] + 1:]
        else:
            at[cell] = len(out)
            out.append(cell)
    return np.array(out)
