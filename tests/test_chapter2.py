"""Chapter 2's planners against independent references: scipy's shortest paths, networkx's
A* and Dijkstra, scipy's Floyd-Warshall, the exact certificate; the heuristics on cases
whose answer is known by hand; the layouts' optimal lengths; bad maps as one line."""

import math
import subprocess
import sys

import networkx as nx
import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import floyd_warshall as scipy_floyd_warshall

from uavjax.grids.allpairs import FloydConfig, floyd, floyd_warshall, value_iteration, weights
from uavjax.grids.flow import milp
from uavjax.grids.layouts import CELLS, layout
from uavjax.grids.learning import GOAL, OBSTACLE, GeneticConfig, QConfig, _moves, genetic, q_learning
from uavjax.grids.maps import plan, write_map, write_scen
from uavjax.grids.paths import check, without_loops
from uavjax.grids.reactive import FieldConfig, mslap, potential_field
from uavjax.grids.search import astar, dijkstra
from uavjax.studies.chapter2 import exact_length
from verify.grid import GridProblem

SQRT2 = math.sqrt(2.0)


def random_grid(seed, rows=14, cols=17, density=0.28):
    rng = np.random.default_rng(seed)
    free = rng.random((rows, cols)) > density
    free[0, 0] = free[-1, -1] = True
    return GridProblem(free, (0, 0), (rows - 1, cols - 1), "octile")


def graph(problem):
    """networkx graph of the problem's moves (verify.grid's rule), lengths 1 and √2."""
    g = nx.DiGraph()
    w = weights(problem)
    rows, cols = problem.free.shape
    for i, j in zip(*np.nonzero(np.isfinite(w) & (w > 0))):
        g.add_edge((i // cols, i % cols), (j // cols, j % cols), weight=float(w[i, j]))
    return g


def octile(a, b):
    dr, dc = abs(a[0] - b[0]), abs(a[1] - b[1])
    return abs(dr - dc) + SQRT2 * min(dr, dc)


@pytest.mark.parametrize("seed", range(6))
def test_exact_methods_equal_scipy_networkx_and_the_certificate(seed):
    problem = random_grid(seed)
    reference = plan(problem)  # scipy's Dijkstra + the exact certificate
    g = graph(problem)
    try:
        nx_length = nx.astar_path_length(g, problem.start, problem.goal, heuristic=octile, weight="weight")
    except nx.NetworkXNoPath:
        nx_length = math.inf
    assert nx_length == pytest.approx(reference.length)
    if reference.path is None:
        assert astar(problem).status == dijkstra(problem).status == "failed"
        return
    assert reference.certificate.optimal
    exact = exact_length(problem, reference.path)[:2]
    for method in (astar, dijkstra, value_iteration, floyd, milp):
        out = method(problem)
        assert check(problem, out.cells) == "", method.__name__
        assert exact_length(problem, out.cells)[:2] == exact, method.__name__  # equal in Q(√2), not to rounding
    assert astar(problem).info["expanded"] <= dijkstra(problem).info["expanded"]


def test_floyd_warshall_equals_scipy_on_400_cells():
    problem = random_grid(7, rows=20, cols=20)
    w = weights(problem)
    ours = np.asarray(floyd_warshall(w, block=48))  # 400 cells: not a multiple of the block, padded
    dense = np.where(np.isfinite(w), w, 0.0)
    ref = scipy_floyd_warshall(csr_matrix(dense), directed=True)
    assert np.allclose(np.where(np.isinf(ref), -1, ref), np.where(np.isinf(ours), -1, ours), atol=1e-4)
    assert floyd(problem).status == "found"
    big = floyd(layout(1, 80_000), FloydConfig())
    assert big.status == "not_run" and "25.6 GB" in big.reason


def test_layouts_have_their_optimal_lengths_and_scale():
    for k, moves in CELLS.items():
        small = layout(k)
        assert small.free.size == 800
        out = plan(small)
        a, b, _ = exact_length(small, out.path)
        assert a + b == moves and out.certificate.optimal
        big = layout(k, 80_000)
        assert big.free.size == 80_000 and np.array_equal(big.free[::10, ::10], small.free)
        # refined, the optimum is at most 10 x the coarse one: the coarse path refined is a path
        assert plan(big).length <= 10 * out.length + 1e-9
    assert np.array_equal(layout(1).free, layout(1).free[:, ::-1])  # layout 1 is mirror-symmetric
    with pytest.raises(ValueError, match="800 k²"):
        layout(1, 1000)


def test_genetic_fitness_of_a_hand_built_chromosome():
    free = np.ones((3, 4), bool)
    free[1, 1] = False
    # from (0, 0): east (gene 4), south-east into the obstacle (gene 7), east, then south to the goal (2, 3)...
    genes = np.array([4, 7, 4, 6, 6])
    cells, fitness, reached, bad = _moves(free, np.array([0, 0]), np.array([2, 3]), genes, 5, True)
    # (0,0)->(0,1): 1; ->(1,2) diagonal, free cell but its corner (1,1) is an obstacle: √2 (1 + 300);
    # ->(1,3): 1; ->(2,3): the goal: 1 (1 - 0.9); the fifth gene comes after the goal: not counted
    assert bool(reached) and int(bad) == 1
    assert float(fitness) == pytest.approx(1 + SQRT2 * (1 + OBSTACLE) + 1 + (1 + GOAL), rel=1e-6)
    assert np.asarray(cells)[4].tolist() == [2, 3]


def test_genetic_finds_the_optimum_of_an_open_grid():
    problem = GridProblem(np.ones((8, 10), bool), (0, 0), (7, 9), "octile")
    out = genetic(problem, GeneticConfig(population=100, max_generations=3000, patience=400))
    assert out.status == "found" and check(problem, out.cells) == ""
    assert exact_length(problem, out.cells)[2] <= plan(problem).length * 1.1


def test_potential_field_escapes_the_trap_only_with_virtual_obstacles():
    trap = layout(3)
    stuck = potential_field(trap, FieldConfig(virtual=False))
    assert stuck.status == "failed" and "local minimum" in stuck.reason
    free = potential_field(trap, FieldConfig())
    assert free.status == "found" and check(trap, free.cells) == ""


def test_rollout_reaches_the_goal_and_q_learning_learns_the_optimum():
    free = np.ones((5, 5), bool)
    free[2, 1:4] = False
    problem = GridProblem(free, (0, 0), (4, 3), "octile")
    best = exact_length(problem, plan(problem).path)[:2]
    out = q_learning(problem, QConfig(episodes=400, agents=16, seed=1))
    assert out.status == "found" and exact_length(problem, out.cells)[:2] == best
    few = q_learning(problem, QConfig(episodes=1, agents=1, max_steps=2))
    assert few.status == "failed"  # two moves of learning cannot know the way
    assert check(problem, mslap(problem).cells) == ""


def test_loops_are_cut_from_a_walk():
    walk = [(0, 0), (0, 1), (1, 1), (0, 1), (0, 2), (1, 2), (0, 2), (0, 3)]
    assert without_loops(walk).tolist() == [[0, 0], [0, 1], [0, 2], [0, 3]]


def study_eval(*args, cwd):
    return subprocess.run([sys.executable, "-m", "uavjax", "eval", "+experiment=ch2", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


@pytest.mark.parametrize("case", ["in_obstacle", "walled_off", "not_a_map"])
def test_bad_maps_are_one_line_and_exit_3(tmp_path, case, capsys, monkeypatch):
    free = np.ones((6, 8), bool)
    start, goal = (0, 0), (5, 7)
    if case == "in_obstacle":
        free[goal] = False
    if case == "walled_off":
        free[4:, 6] = free[4, 6:] = False
    path = tmp_path / "m.map"
    write_map(path, free)
    write_scen(str(path) + ".scen", "m.map", free, [(start, goal, 1.0)])
    if case == "not_a_map":
        path.write_text("hello\n")
    from uavjax.app.cli import main

    monkeypatch.chdir(tmp_path)  # in this process: the map is read before anything compiles
    with pytest.raises(SystemExit) as exit_:
        main(["eval", "+experiment=ch2", f"ch2.maps=[{path}]", "ch2.sizes=[800]", "ch2.layouts=[]"])
    err = capsys.readouterr().err
    assert exit_.value.code == 3, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0], err


def test_the_study_writes_its_tables_and_figures_and_resumes(tmp_path):
    args = ["ch2.sizes=[800]", "ch2.layouts=[3]", "ch2.repeats=1", "ch2.ga_generations=200",
            "ch2.methods=[potential_field,astar,genetic,milp]", "hydra.run.dir=run"]
    proc = study_eval(*args, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    import csv
    import json

    with open(tmp_path / "run" / "ch2.csv") as f:
        rows = {r["method"]: r for r in csv.DictReader(f)}
    assert rows["astar"]["status"] == rows["milp"]["status"] == "optimal" and float(rows["astar"]["error_pct"]) == 0
    assert float(rows["astar"]["length"]) == pytest.approx(float(rows["astar"]["optimal_length"]))
    summary = json.loads((tmp_path / "run" / "ch2.json").read_text())
    assert summary["exact_optimal"] == {"optimal": 2, "runs": 2}
    table = {t["method"]: t for t in summary["tables"]}
    assert table["astar"]["thesis_max_error_pct"] == 0 and table["astar"]["sizes"]["800"]["time_s"] > 0
    assert (tmp_path / "run" / "ch2-layout3.png").stat().st_size > 20_000
    stamps = {p: p.stat().st_mtime_ns for p in (tmp_path / "run" / "ch2").glob("*.json")}
    again = study_eval(*args, cwd=tmp_path)
    assert again.returncode == 0 and all(p.stat().st_mtime_ns == t for p, t in stamps.items())
