"""Thesis chapter 2 in one run: every planner on every layout x size (the study of
`uavjax eval +experiment=ch2`, one repeat by default), and our A* against networkx's
`astar_path` on the same 80,000-cell layout (graph built beforehand, not timed; the
same octile heuristic; the best of 3 runs each; the lengths must agree).

Last line: ratio=<networkx A* time / ours, 80k cells> exact_optimal=K/N (runs of the
exact methods that found the certified optimum) heuristic_max_error_pct=<max over PF,
GA, MSLAP, RL> methods=<n> cells=<largest grid> study_s=…

    python -m uavjax.bench.chapter2 [--sizes 800 80000 8000000] [--repeats 1] [--out DIR]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path


def networkx_grid(problem):
    """The problem's moves as a networkx graph (cells as (row, col) nodes)."""
    import networkx as nx
    import numpy as np

    from uavjax.grids.paths import moves_of

    g = nx.DiGraph()
    for (dr, dc), length, ok in moves_of(problem):
        for r, c in zip(*np.nonzero(ok)):
            g.add_edge((int(r), int(c)), (int(r + dr), int(c + dc)), weight=length)
    return g


def astar_versus_networkx(cells: int = 80_000, repeats: int = 3) -> dict:
    import networkx as nx

    from uavjax.grids.layouts import layout
    from uavjax.grids.search import astar
    from uavjax.studies.chapter2 import exact_length

    problem = layout(1, cells)
    g = networkx_grid(problem)
    goal = problem.goal

    def octile(a, b=goal):
        dr, dc = abs(a[0] - b[0]), abs(a[1] - b[1])
        return abs(dr - dc) + math.sqrt(2.0) * min(dr, dc)

    astar(problem)  # numba's compile (or its cache), not timed
    ours, theirs = math.inf, math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        mine = astar(problem)
        ours = min(ours, time.perf_counter() - t0)
        t0 = time.perf_counter()
        path = nx.astar_path(g, problem.start, goal, heuristic=octile, weight="weight")
        theirs = min(theirs, time.perf_counter() - t0)
    ours_length = exact_length(problem, mine.cells)[2]
    nx_length = sum(g.edges[a, b]["weight"] for a, b in zip(path, path[1:]))
    return {"ours_s": ours, "networkx_s": theirs, "same_length": abs(ours_length - nx_length) < 1e-6,
            "length": ours_length}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[800, 80_000, 8_000_000])
    parser.add_argument("--layouts", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--methods", nargs="+", default=None)
    parser.add_argument("--out", help="the study's directory (default: a temporary one)")
    args = parser.parse_args(argv)

    from uavjax.studies.chapter2 import METHODS, Chapter2Config, run_chapter2

    study = Chapter2Config(layouts=tuple(args.layouts), sizes=tuple(args.sizes), repeats=args.repeats,
                           methods=tuple(args.methods or METHODS))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or tmp)
        t0 = time.perf_counter()
        summary = run_chapter2(study, out, seed=0, progress=True, plot=bool(args.out))
        study_s = time.perf_counter() - t0
    versus = astar_versus_networkx()
    print(f"A* on layout 1, 80,000 cells: ours {versus['ours_s'] * 1e3:.1f} ms, networkx "
          f"{versus['networkx_s'] * 1e3:.0f} ms, same length {versus['same_length']} ({versus['length']:.4f})")
    exact = summary["exact_optimal"]
    heuristic = summary["heuristic_max_error_pct"]
    print(f"ratio={versus['networkx_s'] / versus['ours_s']:.1f} exact_optimal={exact['optimal']}/{exact['runs']} "
          f"heuristic_max_error_pct={'nan' if heuristic is None else f'{heuristic:.1f}'} "
          f"methods={len(study.methods)} cells={max(study.sizes)} study_s={study_s:.0f} "
          f"same_length={versus['same_length']}")


if __name__ == "__main__":
    main()
