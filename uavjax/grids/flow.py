"""The grid MILP (thesis §2.9, 2.8-2.9: one binary per move, one unit of flow from the
start to the goal) as a planner of the chapter-2 comparison: `verify.grid.solve_milp` in
SCIP within a time limit; a grid whose model does not fit is not run, with the reason."""

from __future__ import annotations

import time
from dataclasses import dataclass

from verify.grid import GridProblem, solve_milp

from .paths import GridPath


@dataclass(frozen=True)
class MilpConfig:
    """time_limit s for SCIP; max_moves: the most binaries built (the Python loop that
    builds them and SCIP's solve: at 80,000 cells, about 570,000 binaries, no answer
    within 5 minutes here)."""

    time_limit: float = 600.0
    max_moves: int = 100_000


def milp(problem: GridProblem, cfg: MilpConfig = MilpConfig()) -> GridPath:
    """The MILP's optimal path, or why there is none."""
    moves = int(problem.free.sum()) * 8  # at most one binary per free cell and direction
    if moves > cfg.max_moves:
        return GridPath.not_run(f"{moves:,} binaries (one per move) > max_moves {cfg.max_moves:,}: the model is "
                                f"built move by move in Python and solved in SCIP, longer than the time limit here")
    t0 = time.perf_counter()
    cost, cells = solve_milp(problem, cfg.time_limit)
    info = {"scip_s": time.perf_counter() - t0, "binaries": moves}
    if cells is None:
        return GridPath.failed(f"SCIP found no optimal path within {cfg.time_limit:g} s", **info)
    return GridPath(cells, info=info)
