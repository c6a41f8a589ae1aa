"""The online grid planner: every window plan certified optimal, the three window solvers
agree on the window optimum, the goal reached without entering an obstacle; the study
through `uavjax eval +experiment=ch4` with its table, figures and resume."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from uavjax.grids import online
from uavjax.studies import chapter4


@pytest.mark.parametrize("name", ["easy", "medium", "hard"])
def test_online_flights_reach_the_goal_with_certified_window_plans(name):
    f = online.fly_online(chapter4.grid_scenario(name), online.OnlineConfig(method="dp"))
    assert f.reached and f.uncertified == 0 and f.incursions == 0
    # 39 king moves is the shortest possible flight from (0, 0) to (39, 19)
    assert 39 <= len(f.path) - 1 <= 50
    assert np.all(np.max(np.abs(np.diff(f.path, axis=0)), axis=1) == 1)  # one cell per step
    if name != "easy":
        assert any(f.refined)  # the intruders come near: σ(φ) > σ_min refines the window


def test_window_solvers_agree_on_the_optimum():
    rng = np.random.default_rng(0)
    free = rng.random((9, 11)) > 0.2
    free[0, 0] = free[8, 10] = True
    weights = rng.random((9, 11)) * 5
    costs = []
    for method in online.METHODS:
        path = online.solve_window(free, weights, (0, 0), (8, 10), method)
        assert online.certify_window(free, weights, path, (8, 10)), method
        costs.append(sum(weights[tuple(c)] + 1 for c in path[1:]))
    np.testing.assert_allclose(costs, costs[0], rtol=1e-9)


def test_randomised_variants_move_the_boxes_reproducibly():
    a, b = chapter4.grid_scenario("hard", 7), chapter4.grid_scenario("hard", 7)
    assert a == b and a != chapter4.grid_scenario("hard")
    with pytest.raises(ValueError, match="grid.scenario"):
        chapter4.grid_scenario("nightmare")
    with pytest.raises(ValueError, match="grid.method"):
        online.OnlineConfig(method="astar")


def test_ch4_experiment_writes_the_table_and_figures_and_resumes(tmp_path, capsys):
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    args = [sys.executable, "-m", "uavjax", "eval", "+experiment=ch4", "grid.variants=0", "grid.methods=[dp,floyd]",
            "grid.scenarios=[easy,hard]", "progress=false", "hydra.run.dir=run"]
    proc = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "run/ch4.json").read_text())
    table = {(r["scenario"], r["method"]): r for r in summary["table"]}
    assert set(table) == {(s, m) for s in ("easy", "hard") for m in ("dp", "floyd")}
    assert all(r["reached"] and r["uncertified"] == 0 for r in table.values())
    for s in ("easy", "hard"):  # both solvers find optimal window plans: the same flights
        assert table[(s, "dp")]["steps"] == table[(s, "floyd")]["steps"]
        assert (tmp_path / f"run/ch4-{s}.png").stat().st_size > 10_000
    assert len(list((tmp_path / "run/flights").glob("*.json"))) == 4
    (tmp_path / "run/flights/hard-0-dp.json").unlink()  # as if interrupted before the last flights
    study = chapter4.Chapter4Config(**{**summary["study"], "scenarios": ("easy", "hard"), "methods": ("dp", "floyd"),
                                      "online": online.OnlineConfig()})
    again = chapter4.run_chapter4(study, tmp_path / "run", progress=False, plot=False)

    def flown(table):  # what the flights did, not how long the solvers took
        return [{k: v for k, v in r.items() if "planning" not in k and "per_step" not in k} for r in table]

    assert flown(again["table"]) == flown(summary["table"])
    from uavjax.app.cli import main

    capsys.readouterr()
    with pytest.raises(SystemExit) as bad:  # the config check, in this process
        main(["eval", "+experiment=ch4", "grid.online.risk.kappa=5"])
    assert bad.value.code == 2 and "risk.kappa: need beta > kappa > 1" in capsys.readouterr().err
