"""The three obstacle layouts of the thesis's planner comparison (§2.10, Figure 2-2), drawn
at 800 cells (40 rows x 20 columns) and refined to 80,000 and 8,000,000 cells.

The thesis gives their properties, not their pictures: layout 1 is symmetric (optimal
path 39 cells), layout 2 asymmetric with the wider, emptier opening on the right that
leads the longer way (40 cells; through the right, 50), layout 3 a local-minimum trap:
the start lies in a cup that opens away from the goal (49 cells). A path's length in
cells is its number of moves: on octile moves an optimal length a + b√2 is unique, so
is a + b. Refining replaces every cell by k x k cells (k = 10 for 80,000 cells, 100 for
8,000,000), so the geometry, and the paths with it, scale by k; the start and goal
become the middle cells of their blocks. `docs/models.md` shows the pictures.
"""

from __future__ import annotations

import math

import numpy as np

from verify.grid import GridProblem

SIZES = (800, 80_000, 8_000_000)
BASE = 800
ROWS, COLS = 40, 20
CELLS = {1: 39, 2: 40, 3: 49}  # the optimal path's moves at 800 cells, octile (tested)


def _drawn(k: int) -> tuple[np.ndarray, tuple, tuple]:
    """Layout k at 800 cells: (free (40, 20), start, goal)."""
    free = np.ones((ROWS, COLS), bool)
    start, goal = (39, 10), (0, 10)
    if k == 1:  # a wide block in the middle and a row of posts below it, mirror-symmetric
        free[12:18, 5:15] = False
        for lo, hi in ((2, 4), (8, 12), (16, 18)):
            free[24:27, lo:hi] = False
    elif k == 2:  # a wall with a 1-cell gap at the left and a 4-cell one at the right, a shelf above the right
        free[27:30, 1:16] = False
        free[23:26, 6:20] = False
    elif k == 3:  # a cup around the start, open at the bottom, away from the goal
        free[6, 2:18] = False
        free[6:37, 2] = False
        free[6:37, 17] = False
        start = (30, 10)
    else:
        raise ValueError(f"layout: must be 1, 2 or 3, got {k!r}")
    return free, start, goal


def refine_factor(cells: int) -> int:
    """k with 800 k² = cells."""
    k = math.isqrt(cells // BASE) if cells > 0 else 0
    if cells <= 0 or BASE * k * k != cells:
        raise ValueError(f"layout cells: must be 800 k² (800, 80000, 8000000, ...), got {cells!r}")
    return k


def layout(k: int, cells: int = BASE, moves: str = "octile") -> GridProblem:
    """Layout k (1, 2, 3) at `cells` cells as a GridProblem."""
    free, start, goal = _drawn(k)
    f = refine_factor(cells)
    middle = lambda cell: (cell[0] * f + f // 2, cell[1] * f + f // 2)
    return GridProblem(np.repeat(np.repeat(free, f, axis=0), f, axis=1), middle(start), middle(goal), moves)


def picture(problem: GridProblem, path=None) -> str:
    """The grid as text: # obstacle, . free, * path, S start, G goal."""
    grid = np.where(problem.free, ".", "#").astype("<U1")
    if path is not None:
        grid[tuple(np.asarray(path).T)] = "*"
    grid[problem.start], grid[problem.goal] = "S", "G"
    return "\n".join("".join(row) for row in grid)
