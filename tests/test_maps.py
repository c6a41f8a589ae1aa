"""Grid paths and their certificates: optimal paths accepted, one step longer rejected,
potentials with one negative reduced cost rejected; the MILP's optimum equals the certified
cost; Moving AI maps and scenarios with their own optimal lengths; the CLI."""

import json
import subprocess
import sys

import numpy as np
import pytest
from test_risk import reference_distance

from uavjax.grids import maps as grid
from verify.grid import GridProblem, certify_path, potentials_from_tree, solve_milp


def random_problem(seed, shape=(14, 22), moves="octile", weighted=False):
    rng = np.random.default_rng(seed)
    free = rng.random(shape) > 0.25
    free[0, 0] = free[-1, -1] = True
    weights = rng.random(shape) * 3 if weighted else None
    return GridProblem(free, (0, 0), (shape[0] - 1, shape[1] - 1), moves, weights)


CASES = [(s, m, w) for s in (1, 2) for m in ("octile", "king") for w in (False, True)]


@pytest.mark.parametrize("seed, moves, weighted", CASES)
def test_optimal_paths_are_certified_and_match_the_references(seed, moves, weighted):
    p = random_problem(seed, moves=moves, weighted=weighted)
    out = grid.plan(p)
    assert out.path is not None and out.certificate.optimal, out.certificate.reason
    assert out.certificate.cost == pytest.approx(out.length, abs=1e-9)
    if not weighted:  # against scipy on an independently written graph
        ref = reference_distance(p.free, p.goal, moves == "octile")
        assert out.length == pytest.approx(ref[p.start], abs=1e-9)


@pytest.mark.parametrize("moves", ["octile", "king"])
def test_the_grid_milp_optimum_equals_the_certified_cost(moves):
    p = random_problem(4, shape=(6, 9), moves=moves, weighted=True)
    out = grid.plan(p)
    assert out.path is not None
    cost, path = solve_milp(p)
    assert cost == pytest.approx(out.certificate.cost, abs=1e-6)
    assert certify_path(p, path, *potentials_from_tree(p, _successor(p))).optimal


def _successor(p):
    from scipy.sparse.csgraph import dijkstra

    cols = p.free.shape[1]
    _, pred = dijkstra(grid.graph_to_goal(p), indices=p.goal[0] * cols + p.goal[1], return_predecessors=True)
    return np.where(pred < 0, -1, pred)


def test_a_longer_path_and_a_negative_reduced_cost_are_rejected():
    p = GridProblem(np.ones((6, 8), bool), (0, 0), (5, 7), "octile")
    out = grid.plan(p)
    a, b, reached = potentials_from_tree(p, _successor(p))
    path = out.path
    k = 2
    here, there = path[k], path[k + 1]
    detour = next(np.array([here[0] + dr, here[1] + dc]) for dr in (-1, 0, 1) for dc in (-1, 0, 1)
                  if (dr, dc) != (0, 0) and 0 <= here[0] + dr < 6 and 0 <= here[1] + dc < 8
                  and max(abs(here[0] + dr - there[0]), abs(here[1] + dc - there[1])) == 1
                  and not np.array_equal([here[0] + dr, here[1] + dc], there))
    longer = np.concatenate([path[: k + 1], detour[None], path[k + 1 :]])
    cert = certify_path(p, longer, a, b, reached)
    assert not cert.optimal and "a shorter path exists" in cert.reason
    bad_a = a.copy()
    bad_a[3, 3] += 1  # its potential now overstates the cost to go: a reduced cost into it or out of it < 0
    cert = certify_path(p, out.path, bad_a, b, reached)
    assert not cert.optimal and "reduced cost < 0" in cert.reason
    assert not certify_path(p, out.path[:-1], a, b, reached).optimal  # stops short of the goal
    jump = out.path.copy()
    jump[1] = jump[1] + 1
    assert "not" in certify_path(p, jump, a, b, reached).reason


def test_moving_ai_maps_and_scenarios(tmp_path):
    rng = np.random.default_rng(5)
    free = rng.random((16, 40)) > 0.3
    cells = np.argwhere(free)
    pairs = [(tuple(cells[i]), tuple(cells[j])) for i, j in rng.integers(0, len(cells), size=(8, 2))]
    lines = []
    for s, g in pairs:  # the .scen's optimal length from an independent reference
        d = reference_distance(free, g, True)[s]
        if np.isfinite(d):
            lines.append((s, g, d))
    grid.write_map(tmp_path / "t.map", free)
    grid.write_scen(tmp_path / "t.scen", "t.map", free, lines)
    assert np.array_equal(grid.read_map(tmp_path / "t.map"), free)
    scen = grid.read_scen(tmp_path / "t.scen")
    assert [(ln.start, ln.goal) for ln in scen] == [(s, g) for s, g, _ in lines]
    for ln in scen:
        out = grid.plan(GridProblem(free, ln.start, ln.goal, "octile"))
        assert out.certificate.optimal and out.length == pytest.approx(ln.optimal, abs=1e-6)
    run = subprocess.run([sys.executable, "-m", "uavjax", "grid", "certify", "t.map", "t.scen", "--json"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    records = json.loads(run.stdout)
    assert len(records) == len(lines) and all(r["certificate"] == "optimal" for r in records)
    assert all(r["length"] == pytest.approx(r["scen_optimal"], abs=1e-6) for r in records)
    (tmp_path / "bad.map").write_text("type octile\nheight 2\nwidth 3\nmap\n..@\n.x.\n")
    bad = subprocess.run([sys.executable, "-m", "uavjax", "grid", "plan", "bad.map", "--start", "0,0", "--goal",
                          "1,0"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert bad.returncode == 3 and "map row 1: unknown cell characters ['x']" in bad.stderr


def test_bad_grid_input_names_the_field():
    free = np.ones((3, 3), bool)
    free[1, 1] = False
    for kw, field in [(dict(start=(1, 1)), "grid.start"), (dict(goal=(5, 0)), "grid.goal"),
                      (dict(moves="queen"), "grid.moves"), (dict(weights=-np.ones((3, 3))), "grid.weights")]:
        args = dict(free=free, start=(0, 0), goal=(2, 2)) | kw
        with pytest.raises(ValueError, match=field):
            GridProblem(**args)
