"""The receding-horizon loop (thesis 3.2): horizon sizing by hand, the flight without
intruders against the closed form, separation from an intruder on a collision course."""

import dataclasses
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

import verify
from uavjax.plan.horizon import (
    HorizonConfig,
    Mission,
    cube_edge,
    fly_mission,
    fly_missions,
    relation,
    t_collision,
)
from uavjax.studies import chapter3

CFG = HorizonConfig()


def test_sizing_head_on():
    uav, ia = np.array([30.0, 0.0]), np.array([-40.0, 0.5])
    assert relation(CFG, uav, ia) == "head_on"
    e = cube_edge(CFG, 35.0, 30.0, [("head_on", 40.0)])
    assert (e.l1, e.l2, e.l3, e.l4) == (0.0, 16 * 70.0, 0.0, 350.0)  # L2 = Q2 (|v_uav| + |v_ia|)
    assert e.length == 1120.0


def test_sizing_crossing_with_two_collisions():
    assert relation(CFG, np.array([30.0, 0.0]), np.array([0.0, -40.0])) == "crossing"
    e = cube_edge(CFG, 35.0, 30.0, [("crossing", 40.0), ("crossing", 0.0)])  # an intruder and a pop-up
    assert e.l1 == pytest.approx(1.05 * 10 * 35.0)  # L1 = r^(O-1) Q1 v_max_total, O = 2
    assert (e.l2, e.l3, e.l4) == (0.0, 0.0, 350.0)
    assert e.length == pytest.approx(367.5)


def test_sizing_overtaking():
    uav, ia = np.array([20.0, 0.0]), np.array([45.0, 2.0])
    assert relation(CFG, uav, ia) == "behind"
    assert relation(CFG, ia, uav) == "ahead"  # the other way round it is the one overtaken
    speed = float(np.linalg.norm(ia))
    e = cube_edge(CFG, 35.0, 20.0, [("behind", speed)])
    assert e.l3 == pytest.approx(5 * (speed - 20.0))  # L3 = Q3 (|v_ia| - |v_uav|)
    assert (e.l1, e.l2, e.length) == (0.0, 0.0, 350.0)  # L4 = Q4 v_max_total wins
    assert cube_edge(CFG, 35.0, 20.0, [("behind", 15.0)]).l3 == 0.0  # slower from behind: no L3


def test_t_collision():
    assert t_collision([0.0, 0.0], [300.0, 400.0], 35.0) == pytest.approx(500 / 35)
    assert t_collision([0.0, 0.0, 0.0], [300.0, 400.0, 0.0], 35.0, 5.0) == pytest.approx(500 / math.hypot(35, 5))


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="horizon.loop.method"):
        HorizonConfig(method="sometimes")
    with pytest.raises(ValueError, match="horizon.loop.r: must be >= 1"):
        HorizonConfig(r=0.5)
    with pytest.raises(ValueError, match="horizon.formations"):
        chapter3.Chapter3Config(formations=("diamond",))
    m = chapter3.mission("linear", 1, intruders="none")
    assert len(chapter3.mission("trapezoid", 2, n_uavs=5).problem.vehicles) == 5  # 3 to 5 UAVs
    with pytest.raises(ValueError, match="n_uavs"):
        chapter3.mission("linear", 1, n_uavs=6)
    with pytest.raises(ValueError, match="mission.intruders: shape"):
        Mission("bad", m.problem, np.zeros((1, 3, 2)))


def _closed_form(problem: verify.Problem, s0: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """s_t = A^t s0 + Σ_k A^(t-1-k) B u_k with A = [[I, dt I], [0, I]], B = [[dt²/2m I], [dt/m I]]."""
    dt, m, d = problem.dt, problem.vehicles[0].mass, problem.dim
    eye = np.eye(d)
    A = np.block([[eye, dt * eye], [0 * eye, eye]])
    B = np.vstack([dt**2 / (2 * m) * eye, dt / m * eye])
    out = [s0]
    for t in range(controls.shape[0]):
        out.append(np.linalg.matrix_power(A, t + 1) @ s0
                   + sum(np.linalg.matrix_power(A, t - k) @ B @ controls[k] for k in range(t + 1)))
    return np.array(out)


def test_flight_without_intruders_is_the_predefined_path():
    m = chapter3.mission("triangle", 2, intruders="none")
    flight = fly_mission(m, CFG)
    assert flight.planned[0] and not any(flight.planned[1:]) and not any(flight.horizon)
    assert flight.certified[0] is True
    predefined = verify.certify(m.problem, verify.Plan(flight.states, flight.controls), verify.Limits(gap=1e-4))
    assert predefined.verdict == "certified"  # the flight IS the certified optimal plan of the mission
    for c in range(len(m.problem.vehicles)):
        np.testing.assert_allclose(flight.states[c], _closed_form(m.problem, flight.states[c, 0], flight.controls[c]),
                                   atol=1e-6)


def _mission(intruder_start, intruder_velocity) -> Mission:
    """One UAV 900 m east at 30 m/s and one intruder flying straight."""
    T = 40
    uav = verify.Vehicle(initial_state=np.array([100.0, 300.0, 30.0, 0.0]), goal=np.array([1000.0, 300.0]), mass=2.0,
                         v_max=35.0, f_max=20.0, waypoints=np.zeros((0, 2)))
    p = verify.Problem(dim=2, dt=1.0, horizon=T, position_min=np.zeros(2), position_max=np.array([1200.0, 700.0]),
                       vehicles=(uav,), corner_margin=12.4, fuel_weight=1e-3)
    path = intruder_start + np.arange(T + 1)[:, None] * intruder_velocity
    return Mission("one-uav", p, path[None])


HEAD_ON = (np.array([1100.0, 305.0]), np.array([-30.0, 0.0]))  # at 30 m/s straight at the UAV along its route


def _head_on(method: str) -> tuple[Mission, dict]:
    m = _mission(*HEAD_ON)
    return m, fly_mission(m, dataclasses.replace(CFG, method=method))


@pytest.mark.parametrize("method", ["dynamic", "fixed"])
def test_separation_from_an_intruder_on_a_collision_course(method):
    m, flight = _head_on(method)
    row = chapter3.score(m, flight, CFG.threat_radius)
    assert row["los_count"] == 0 and row["min_separation_intruder_m"] >= CFG.threat_radius
    assert row["failed"] == 0 and row["uncertified"] == 0 and row["cost"] is not None
    planned = [c for c in flight.certified if c is not None]
    assert planned and all(planned)
    if method == "dynamic":
        assert any(flight.horizon) and not all(flight.planned)
        edges = [e for e in flight.edge if not math.isnan(e)]
        assert max(edges) == pytest.approx(16 * (30 + 30), rel=0.1)  # head-on: L2 = Q2 V_rel
    else:
        assert all(flight.planned) and not any(flight.horizon)
    # flying straight on at 30 m/s would have hit it
    straight = np.array([100.0, 300.0]) + np.arange(21)[:, None] * np.array([30.0, 0.0])
    assert np.min(np.linalg.norm(straight - m.intruders[0][:21], axis=-1)) < 30


def test_relax_loop_is_batched_exact_and_reproducible():
    cfg = dataclasses.replace(CFG, planner="relax", relax_iterations=150, relax_restarts=4)
    missions = [_mission(*HEAD_ON), _mission(np.array([1000.0, 600.0]), np.array([-20.0, -10.0]))]
    flights = fly_missions(missions, cfg)
    for mission, flight in zip(missions, flights):
        row = chapter3.score(mission, flight, CFG.threat_radius)
        assert row["failed"] == 0 and row["los_count"] == 0 and row["cost"] is not None
        assert all(c is False for c in flight.certified if c is not None)  # relaxed plans prove no bound
    again = fly_missions(missions, cfg)
    for a, b in zip(flights, again):
        np.testing.assert_array_equal(a.states, b.states)


def test_ch3_experiment_writes_table_and_figures_and_resumes(tmp_path, capsys):
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    args = [sys.executable, "-m", "uavjax", "eval", "+experiment=ch3_formations", "horizon.formations=[linear]",
            "horizon.scenarios=[2]", "horizon.methods=[dynamic]", "progress=false", "hydra.run.dir=run"]
    proc = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "run/ch3.json").read_text())
    (row,) = summary["table"]
    assert row["mission"] == "linear-s2" and row["los_count_dynamic"] == 0 and row["uncertified_dynamic"] == 0
    assert row["min_separation_intruder_m_dynamic"] >= 75.0 and row["arrival_dynamic"] > 0
    assert (tmp_path / "run/ch3-linear-s2.png").stat().st_size > 10_000
    assert (tmp_path / "run/ch3-time-linear.png").stat().st_size > 10_000
    saved = tmp_path / "run/flights/linear-s2-dynamic.json"
    before = saved.read_text()
    study = chapter3.Chapter3Config(formations=("linear",), scenarios=(2,), methods=("dynamic",))
    again = chapter3.run_chapter3(study, tmp_path / "run", progress=False, plot=False)  # reuses the flight
    assert saved.read_text() == before and again["table"] == summary["table"]
    from uavjax.app.cli import main

    capsys.readouterr()
    with pytest.raises(SystemExit) as bad:  # the config check, in this process
        main(["eval", "+experiment=ch3_formations", "horizon.loop.r=0.5"])
    assert bad.value.code == 2 and "horizon.loop.r: must be >= 1" in capsys.readouterr().err
