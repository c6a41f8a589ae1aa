"""Thesis chapter 2: every planner on every layout x size, each answer held against the
optimum proven by `verify.grid`'s exact certificate (`uavjax eval +experiment=ch2`).

One row per method x layout x size x repeat, each computed once and saved in `ch2/` (a
rerun reuses it): time, path length, error (2.19) = 100 (L - L*) / L* against the
certified optimum L*, status (optimal / suboptimal / failed / not run, with the reason).
`ch2.csv`, `ch2.json` (the three tables beside the thesis's Tables 2.1-2.3),
`ch2-layout<k>.png` (the layout at 800 cells with every method's path, and time against
cells on log axes) and a table on the terminal. Moving AI maps (`ch2.maps`) are further
layouts, at their own size, from the longest line of the `.scen` beside them.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from verify import write_json_atomic
from verify.grid import GridProblem, path_cost

from ..grids.allpairs import FloydConfig, ValueConfig, floyd, value_iteration
from ..grids.flow import MilpConfig, milp
from ..grids.layouts import SIZES, layout, refine_factor
from ..grids.learning import GeneticConfig, QConfig, genetic, q_learning
from ..grids.maps import MapError, plan, read_map, read_scen
from ..grids.paths import GridPath, check
from ..grids.reactive import FieldConfig, RolloutConfig, mslap, potential_field
from ..grids.search import SearchConfig, astar, dijkstra
from ..records import computed_once, write_csv

METHODS = ("potential_field", "floyd_warshall", "genetic", "mslap", "astar", "dijkstra", "dp", "rl", "milp")
EXACT = ("floyd_warshall", "astar", "dijkstra", "dp", "milp")
LABELS = {"potential_field": "Potential field", "floyd_warshall": "Floyd-Warshall", "genetic": "Genetic algorithm",
          "mslap": "MSLAP", "astar": "A*", "dijkstra": "Dijkstra", "dp": "DP (value iteration)",
          "rl": "Approximate RL (Q-learning)", "milp": "MILP"}
# The thesis's Tables 2.1-2.3 (its seconds at 800 / 80,000 / 8,000,000 cells, its max error %),
# to print beside ours; it has no DP row.
THESIS = {
    1: {"potential_field": ((1.3525, 5.7865, 7.6534), 15.384), "floyd_warshall": ((2.3525, 95.6525, 10410.7844), 0),
        "genetic": ((2.3551, 67.7659, 2659.6529), 5.1282), "mslap": ((0.9257, 2.3521, 3.3012), 15.384),
        "astar": ((1.3102, 86.2386, 9859.2531), 0), "dijkstra": ((2.2561, 109.2369, 9962.0125), 0),
        "rl": ((22.0125, 625.3258, 14471.7486), 0), "milp": ((1.0652, 36.5624, 3502.3587), 0)},
    2: {"potential_field": ((1.4355, 6.0015, 7.6474), 20.24), "floyd_warshall": ((2.3525, 103.6015, 11410.7844), 0),
        "genetic": ((3.8510, 72.2531, 2659.6529), 20), "mslap": ((0.8745, 1.2531, 2.4692), 20),
        "astar": ((1.7125, 93.6781, 10256.238), 0), "dijkstra": ((2.9874, 114.4528, 10257.2531), 0),
        "rl": ((24.5781, 768.2354, 16253.2578), 0), "milp": ((1.4635, 42.1504, 3518.2153), 0)},
    3: {"potential_field": ((4.4355, 13.0015, 101.6474), 20.408), "floyd_warshall": ((4.3571, 148.3259, 14253.6571), 0),
        "genetic": ((4.7821, 106.3257, 2659.6529), 16.3261), "mslap": ((0.9705, 1.7451, 4.3259), 28.57),
        "astar": ((2.3256, 146.3259, 14253.9847), 0), "dijkstra": ((3.0001, 198.3251, 17452.3259), 0),
        "rl": ((27.5781, 854.2354, 203289.2578), 0), "milp": ((2.3560, 62.8569, 3512.4571), 0)},
}


@dataclass(frozen=True)
class Chapter2Config:
    """`ch2.*` of `uavjax eval +experiment=ch2`: layouts (1-3), sizes (800 k² cells), methods,
    repeats (the thesis ran each 3 times), moves (octile: d = 1 or √2, 2.17; king: unit
    diagonals), Moving AI maps to add; each method's limits: milp_time_limit s,
    milp_max_moves binaries, fw_max_cells, the GA's population / generations / patience /
    time limit, Q-learning's episodes / agents / starts / largest grid, the potential
    field's move budget (per cell)."""

    layouts: tuple[int, ...] = (1, 2, 3)
    sizes: tuple[int, ...] = SIZES
    methods: tuple[str, ...] = METHODS
    repeats: int = 3
    moves: str = "octile"
    maps: tuple[str, ...] = ()
    milp_time_limit: float = 600.0
    milp_max_moves: int = 100_000
    fw_max_cells: int = 12_000
    ga_population: int = 200
    ga_generations: int = 15_000
    ga_patience: int = 1_000
    ga_time_limit: float = 120.0
    rl_episodes: int = 2_000
    rl_agents: int = 64
    rl_starts: str = "start"
    rl_max_cells: int = 100_000
    field_max_moves: float = 20.0

    def __post_init__(self):
        def bad(name, why):
            raise ValueError(f"ch2.{name}: {why}, got {getattr(self, name)!r}")

        if not set(self.layouts) <= {1, 2, 3}:
            bad("layouts", "each one of 1, 2, 3")
        for s in self.sizes:
            try:
                refine_factor(s)
            except ValueError:
                bad("sizes", "each 800 k² cells (800, 80000, 8000000, ...)")
        if not set(self.methods) <= set(METHODS):
            bad("methods", f"each one of {METHODS}")
        if self.repeats < 1:
            bad("repeats", "must be >= 1")
        if self.moves not in ("octile", "king"):
            bad("moves", "must be 'octile' or 'king'")
        for path in self.maps:  # bad maps are bad input: found now, not an hour into the study
            if not Path(path).is_file():
                raise MapError(f"ch2.maps: {path}: no such file")
            if not _scen_of(path).is_file():
                raise MapError(f"ch2.maps: {path}: no {_scen_of(path).name} beside it (the start and goal)")
            problem = map_problem(path, self.moves)
            if plan(problem, certify=False).path is None:
                raise MapError(f"ch2.maps: {path}: the goal {problem.goal} cannot be reached from the start "
                               f"{problem.start} (walled off)")


def _scen_of(map_path) -> Path:
    return Path(str(map_path) + ".scen")  # Moving AI's naming: NAME.map and NAME.map.scen


def map_problem(path, moves: str) -> GridProblem:
    """A Moving AI map with its .scen's longest line as start and goal; bad input raises
    MapError naming the file and the reason."""
    free = read_map(path)
    lines = read_scen(_scen_of(path))
    if not lines:
        raise MapError(f"{_scen_of(path)}: no scenario lines")
    line = max(lines, key=lambda ln: ln.optimal)
    try:
        return GridProblem(free, line.start, line.goal, moves)
    except ValueError as e:  # a start or goal in an obstacle, or off the map
        raise MapError(f"ch2.maps: {path}: {e}") from None


def run_method(name: str, problem: GridProblem, study: Chapter2Config, unit: float, seed: int) -> GridPath:
    """One run of method `name` with the study's settings."""
    if name == "rl" and problem.free.size > study.rl_max_cells:
        return GridPath.not_run(f"a Q table of {problem.free.size:,} cells x 8 moves learns too slowly here "
                                f"(rl_max_cells {study.rl_max_cells:,})")
    calls = {
        "potential_field": lambda: potential_field(problem, FieldConfig(unit=unit, max_moves=study.field_max_moves)),
        "floyd_warshall": lambda: floyd(problem, FloydConfig(max_cells=study.fw_max_cells)),
        "genetic": lambda: genetic(problem, GeneticConfig(study.ga_population, study.ga_generations, study.ga_patience,
                                                          time_limit=study.ga_time_limit, seed=seed)),
        "mslap": lambda: mslap(problem, RolloutConfig()),
        "astar": lambda: astar(problem, SearchConfig()),
        "dijkstra": lambda: dijkstra(problem, SearchConfig()),
        "dp": lambda: value_iteration(problem, ValueConfig()),
        "rl": lambda: q_learning(problem, QConfig(study.rl_episodes, study.rl_agents, starts=study.rl_starts,
                                                  seed=seed)),
        "milp": lambda: milp(problem, MilpConfig(study.milp_time_limit, study.milp_max_moves)),
    }
    return calls[name]()


def exact_length(problem: GridProblem, cells) -> tuple:
    """(a, b, float a + b√2) of a checked path."""
    a, b = path_cost(problem, cells)
    return a, b, float(a) + b * math.sqrt(2.0)


def optimum(problem: GridProblem) -> dict:
    """The certified optimum: scipy's Dijkstra, then `verify.grid`'s exact certificate."""
    out = plan(problem, certify=True)
    if out.path is None:
        raise MapError("the goal cannot be reached from the start (walled off)")
    if not out.certificate.optimal:
        raise RuntimeError(f"the reference path failed its certificate: {out.certificate.reason}")
    a, b, length = exact_length(problem, out.path)
    return {"a": int(a), "b": int(b), "length": length, "moves": int(a + b), "plan_s": out.plan_s,
            "certify_s": out.certify_s}


def one_row(name: str, problem: GridProblem, best: dict, study: Chapter2Config, unit: float, seed: int) -> dict:
    t0 = time.perf_counter()
    out = run_method(name, problem, study, unit, seed)
    seconds = time.perf_counter() - t0
    row = {"time_s": seconds if out.status != "not_run" else None, "status": out.status, "reason": out.reason,
           "length": None, "moves": None, "error_pct": None, **{f"info_{k}": v for k, v in out.info.items()}}
    if out.cells is not None:
        wrong = check(problem, out.cells)
        if wrong:
            row.update(status="failed", reason=f"invalid path: {wrong}")
            return row
        a, b, length = exact_length(problem, out.cells)
        optimal = (a, b) == (best["a"], best["b"])
        row.update(length=length, moves=int(a + b), status="optimal" if optimal else "suboptimal",
                   error_pct=0.0 if optimal else 100 * (length - best["length"]) / best["length"])  # (2.19)
    return row


def run_chapter2(study: Chapter2Config, out_dir, seed: int = 0, progress: bool = True, plot: bool = True) -> dict:
    """Every method x layout x size x repeat (module docstring); returns the summary."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    out_dir = Path(out_dir)
    (out_dir / "ch2").mkdir(parents=True, exist_ok=True)
    cases = [(f"layout{k}", s, lambda k=k, s=s: layout(k, s, study.moves), refine_factor(s))
             for k in study.layouts for s in study.sizes]
    cases += [(Path(m).stem, None, lambda m=m: map_problem(m, study.moves), 1.0) for m in study.maps]
    rows = []
    with Progress(TextColumn("chapter 2"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[now]}"),
                  TimeElapsedColumn(), disable=not progress) as bar:
        task = bar.add_task("runs", total=len(cases) * len(study.methods) * study.repeats, now="")
        for name, size, make, unit in cases:
            problem = make()
            cells = problem.free.size
            tag = f"{name}-{cells}-{study.moves}"
            best = computed_once(out_dir / "ch2" / f"{tag}-optimum.json", lambda: optimum(problem))
            for method in study.methods:
                for r in range(study.repeats):
                    bar.update(task, now=f"{name} {cells:,} cells: {method} #{r + 1}")
                    key = dataclasses.replace(study, maps=(), layouts=(), sizes=(), methods=(method,), repeats=1)
                    path = out_dir / "ch2" / f"{tag}-{method}-{r}-{_tag(key, seed)}.json"
                    row = computed_once(path, lambda: one_row(method, problem, best, study, unit, seed + r))
                    rows.append({"layout": name, "cells": cells, "method": method, "repeat": r,
                                 "optimal_length": best["length"], "optimal_moves": best["moves"], **row})
                    bar.advance(task)
    write_csv(out_dir / "ch2.csv", _flat(rows))
    tables = tables_of(rows, study)
    summary = {"study": dataclasses.asdict(study), "seed": seed, "tables": tables,
               "exact_optimal": _exact_optimal(rows), "heuristic_max_error_pct": _heuristic_max(rows)}
    write_json_atomic(out_dir / "ch2.json", summary)
    _print(tables)
    if plot:
        for k in study.layouts:
            figure(out_dir / f"ch2-layout{k}.png", k, study, rows, seed)
    return summary


def _tag(settings, seed) -> str:
    from ..records import fingerprint

    return fingerprint(settings, seed)


def _flat(rows: list[dict]) -> list[dict]:
    columns = list(dict.fromkeys(k for r in rows for k in r))
    return [{k: r.get(k, "") if r.get(k) is not None else "" for k in columns} for r in rows]


def _exact_optimal(rows) -> dict:
    """Among exact methods' runs (not "not run"): how many found the proven optimum."""
    runs = [r for r in rows if r["method"] in EXACT and r["status"] != "not_run"]
    return {"optimal": sum(r["status"] == "optimal" for r in runs), "runs": len(runs)}


def _heuristic_max(rows) -> float | None:
    errors = [r["error_pct"] for r in rows if r["method"] not in EXACT and r["error_pct"] is not None]
    return max(errors) if errors else None


def tables_of(rows, study: Chapter2Config) -> list[dict]:
    """Per layout and method: mean time per size, max error over sizes and repeats, the
    statuses, and the thesis's figures beside them."""
    out = []
    for name in dict.fromkeys(r["layout"] for r in rows):
        k = int(name[6:]) if name.startswith("layout") else None
        for method in study.methods:
            mine = [r for r in rows if r["layout"] == name and r["method"] == method]
            per_size = {}
            for cells in dict.fromkeys(r["cells"] for r in mine):
                runs = [r for r in mine if r["cells"] == cells]
                times = [r["time_s"] for r in runs if r["time_s"] is not None]
                per_size[str(cells)] = {
                    "time_s": float(np.mean(times)) if times else None,
                    "status": "/".join(sorted({r["status"] for r in runs})),
                    "max_error_pct": max((r["error_pct"] for r in runs if r["error_pct"] is not None), default=None),
                    "reason": next((r["reason"] for r in runs if r["reason"]), ""),
                }
            errors = [s["max_error_pct"] for s in per_size.values() if s["max_error_pct"] is not None]
            thesis = THESIS.get(k, {}).get(method)
            out.append({"layout": name, "method": method, "sizes": per_size,
                        "max_error_pct": max(errors) if errors else None,
                        "thesis_time_s": None if thesis is None else dict(zip(map(str, SIZES), thesis[0])),
                        "thesis_max_error_pct": None if thesis is None else thesis[1]})
    return out


def _print(tables) -> None:
    from rich.console import Console
    from rich.table import Table

    sizes = list(dict.fromkeys(c for t in tables for c in t["sizes"]))
    for name in dict.fromkeys(t["layout"] for t in tables):
        t = Table(title=f"chapter 2, {name}: seconds (the thesis's in brackets), max error % (2.19)")
        t.add_column("method")
        for c in sizes:
            t.add_column(f"{int(c):,} cells", justify="right")
        t.add_column("max error %", justify="right")
        for row in (r for r in tables if r["layout"] == name):
            cells = []
            for c in sizes:
                s = row["sizes"].get(c)
                if s is None:
                    cells.append("")
                    continue
                thesis = row["thesis_time_s"] and row["thesis_time_s"].get(c)
                shown = "not run" if s["time_s"] is None else f"{s['time_s']:.3g}"
                if s["status"] == "failed":
                    shown += " failed"
                cells.append(shown + (f" [{thesis:.4g}]" if thesis else ""))
            err = "-" if row["max_error_pct"] is None else f"{row['max_error_pct']:.2f}"
            if row["thesis_max_error_pct"] is not None:
                err += f" [{row['thesis_max_error_pct']:.4g}]"
            t.add_row(LABELS[row["method"]], *cells, err)
        Console().print(t)


def figure(path: Path, k: int, study: Chapter2Config, rows, seed: int) -> None:
    """Layout k at 800 cells with every method's path; time against cells (log-log)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    problem = layout(k, 800, study.moves)
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 6), gridspec_kw={"width_ratios": [1, 1.6]})
    left.imshow(~problem.free, cmap="Greys", origin="upper")
    for i, method in enumerate(study.methods):
        out = run_method(method, problem, study, 1.0, seed)
        if out.cells is not None and not check(problem, out.cells):
            jitter = 0.08 * (i - len(study.methods) / 2)
            left.plot(out.cells[:, 1] + jitter, out.cells[:, 0] + jitter, lw=1.2, label=LABELS[method])
    left.plot(problem.start[1], problem.start[0], "go", ms=7)
    left.plot(problem.goal[1], problem.goal[0], "r*", ms=11)
    left.set(title=f"layout {k}, 800 cells", xticks=[], yticks=[])
    left.legend(fontsize=6, loc="lower left", bbox_to_anchor=(1.0, 0.0))
    name = f"layout{k}"
    for method in study.methods:
        mine = [r for r in rows if r["layout"] == name and r["method"] == method and r["time_s"] is not None]
        sizes = sorted({r["cells"] for r in mine})
        if sizes:
            times = [np.mean([r["time_s"] for r in mine if r["cells"] == s]) for s in sizes]
            right.loglog(sizes, times, "o-", label=LABELS[method])
    right.set(xlabel="cells", ylabel="time (s)", title="time against cells (not run: no point)")
    right.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
