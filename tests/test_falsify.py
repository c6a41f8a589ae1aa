"""Falsification: the search coordinates against the family's own draws, gradients of the
objective against finite differences, the search against a closed-form worst heading, the
cross-entropy method against Monte Carlo, the failures' bundle replayed by the eval,
resuming, and the causes against hand-built cases."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import verify
from uavjax.app.falsify_job import cause_of, decide, falsify, search
from uavjax.plan.pipeline import fly_scenario, run_one
from uavjax.sim.scenario import IntruderDraws, ScenarioConfig, bundled, sample_encounter, sample_one, with_draws
from uavjax.sim.setup import PlannerConfig, Setup
from uavjax.studies.falsify import (
    FalsifyConfig,
    candidate,
    context,
    objective_of,
    search_step,
    start_chains,
    to_draws,
    to_search,
)

KEY = jax.random.key(0)
SMALL = ScenarioConfig(dim=3, horizon=40, airspace=(1200.0, 1200.0, 300.0), n_uavs=(1, 2), n_intruders=(1, 2),
                       n_boxes=(0, 1), n_popups=(0, 1), encounter_window=(0.3, 0.7), miss_distance=200.0)
STRAIGHT = Setup(scenario=SMALL, planner=PlannerConfig(name="straight"))


def test_the_search_coordinates_are_the_familys_draws():
    def one(i):
        scenario, draws, noise = context(STRAIGHT, KEY, i)
        z = to_search(SMALL, draws, noise)
        enc = candidate(SMALL, scenario, draws, z)
        return (draws, to_draws(SMALL, draws, z), enc.intruder, sample_one(jax.random.split(KEY)[0], SMALL, i).intruder,
                fly_scenario(STRAIGHT, enc, KEY, i).metrics, run_one(STRAIGHT, KEY, i).metrics)

    draws, again, ours, family, flown, evaluated = jax.jit(jax.vmap(one))(jnp.arange(4))
    for name, a in vars(draws).items():
        np.testing.assert_allclose(getattr(again, name), a, atol=1e-6, err_msg=name)
    # the candidate at the context's draws is the family's scenario, and flies as the eval flies it
    np.testing.assert_allclose(ours, family, atol=1e-6)
    for name in ("min_horizontal", "min_vertical", "track_rmse", "nmac"):
        np.testing.assert_allclose(getattr(flown, name), getattr(evaluated, name), atol=1e-6, err_msg=name)


def test_monte_carlo_is_the_eval_of_the_family(tmp_path):
    res = search(STRAIGHT, FalsifyConfig(starts=8, budget_s=0, rounds=1), "monte_carlo", 0, tmp_path)
    nmac = jax.jit(jax.vmap(lambda i: run_one(STRAIGHT, KEY, i).metrics.nmac))(jnp.arange(8))
    assert 0 < len(res["failures"]["index"]) < 8
    np.testing.assert_array_equal(np.sort(res["failures"]["index"]), np.flatnonzero(np.asarray(nmac) > 0))


def test_aimed_candidates_start_with_every_miss_at_zero_and_monte_carlo_stays_the_family(tmp_path):
    """`falsify.aimed`: a chain starts at its context's draws but for the miss offsets, all 0
    (the gradient search's chains; the cross-entropy method's start the same way); against
    `straight`, whose UAVs fly the nominal routes the intruders are aimed at, every context
    the cross-entropy method flies aimed is an NMAC, while Monte Carlo (the same settings)
    flies the family's draws."""
    fcfg = FalsifyConfig(aimed=True, aim_steps=0, starts=8, budget_s=0, rounds=1)
    aimed, _ = start_chains(STRAIGHT, fcfg, KEY, jnp.arange(8))
    drawn, _ = start_chains(STRAIGHT, dataclasses.replace(fcfg, aimed=False), KEY, jnp.arange(8))
    assert np.all(np.asarray(aimed.miss) == 0) and np.all(np.asarray(drawn.miss) != 0)
    for name in ("anchor_time", "speed", "heading", "turn_rate", "accel", "climb", "noise"):
        np.testing.assert_array_equal(getattr(aimed, name), getattr(drawn, name), err_msg=name)
    configs = {"cem": dataclasses.replace(fcfg, method="cem"), "monte_carlo": fcfg}
    found = {m: search(STRAIGHT, c, m, 0, tmp_path / m)["failures"] for m, c in configs.items()}
    assert len(found["cem"]["index"]) == 8 > len(found["monte_carlo"]["index"])
    assert np.all(found["cem"]["draw_miss"] == 0) and np.all(found["monte_carlo"]["draw_miss"] != 0)


def test_the_cross_entropy_method_finds_more_failures_than_monte_carlo_that_replay_and_resume(tmp_path):
    """Where a hit is rare (a 400-m miss σ against the straight planner), 5 rounds of 32:
    the cross-entropy method's failures outnumber Monte Carlo's (measured: 69 against 31;
    29 with neither the proposal nor the selection ever refit), each in a context of its
    own; each is an NMAC again when its recorded draws are flown by the eval's pipeline;
    and a search resumed from its saved state (the proposal's and the selection's
    included) finds what the uninterrupted one found."""
    wide = dataclasses.replace(SMALL, miss_distance=400.0)
    setup = Setup(scenario=wide, planner=PlannerConfig(name="straight"))
    fcfg = FalsifyConfig(method="cem", starts=32, budget_s=0, rounds=5)
    summary = falsify(setup, fcfg, 0, tmp_path, progress=False, plot=True)
    n_cem, n_mc = (summary["methods"][m]["failures"] for m in ("cem", "monte_carlo"))
    assert n_cem > 1.5 * n_mc > 0, (n_cem, n_mc)
    assert (tmp_path / "falsify.png").exists()
    found = search(setup, fcfg, "cem", 0, tmp_path / "search-cem")["failures"]  # read back: its rounds are done
    assert len(found["index"]) == n_cem
    assert len(set(found["index"].tolist())) == len(found["index"])
    draws = IntruderDraws(**{f.name: jnp.asarray(found[f"draw_{f.name}"]) for f in dataclasses.fields(IntruderDraws)})

    def again(i, d):
        base, _, noise = context(setup, KEY, i)
        return fly_scenario(setup, with_draws(wide, base, d, noise), KEY, i).metrics.nmac

    assert np.all(np.asarray(jax.jit(jax.vmap(again))(jnp.asarray(found["index"]), draws)) > 0)
    search(setup, dataclasses.replace(fcfg, rounds=3), "cem", 0, tmp_path / "resumed")
    resumed = search(setup, fcfg, "cem", 0, tmp_path / "resumed")
    for k in ("index", "closest", "draw_miss"):
        np.testing.assert_array_equal(resumed["failures"][k], found[k])


@pytest.mark.parametrize("planner", [PlannerConfig(name="straight"),
                                     PlannerConfig(name="relax", iterations=15, restarts=1, arrival_offsets=(0,),
                                                   lookahead=40.0)])
def test_gradients_of_the_objective_match_central_differences(planner):
    setup = Setup(scenario=SMALL, planner=planner)
    fcfg = FalsifyConfig(temperature=0.2)
    index = 3
    f, z0 = objective_of(setup, fcfg, KEY, index)
    f = jax.jit(f)
    grad = jax.jit(jax.grad(f))(z0)
    h = 1e-5
    checked = []
    for name in ("anchor_time", "miss", "speed", "heading", "climb", "noise"):
        g = np.asarray(getattr(grad, name))
        where = np.unravel_index(np.argmax(np.abs(g)), g.shape)  # the entry that matters most
        def moved(dx):
            a = getattr(z0, name)
            return dataclasses.replace(z0, **{name: a.at[where].add(dx)})
        fd = (f(moved(h)) - f(moved(-h))) / (2 * h)
        np.testing.assert_allclose(g[where], fd, rtol=2e-3, atol=1e-7, err_msg=f"{planner.name}: {name}")
        checked.append(abs(g[where]) > 1e-6)
    assert sum(checked[:4]) >= 3  # the geometry's gradients are not all zero
    if planner.name == "relax":
        assert checked[-1]  # the ADS-B noise moves the relaxation's plan through the tracker


LINE = ScenarioConfig(dim=2, horizon=120, dt=0.5, airspace=(2000.0, 2000.0), n_uavs=(1, 1), n_intruders=(1, 1),
                      n_boxes=(0, 0), n_popups=(0, 0), motion_probs=(1.0, 0.0, 0.0), uav_cruise=(20.0, 20.0),
                      intruder_speed=(40.0, 40.0), encounter_window=(0.5, 0.5), miss_distance=300.0)


def _worst_headings(scenario, draws):
    """Closed form: the headings whose relative velocity is parallel to the miss offset (the
    straight intruder's line then passes through the straight UAV), with the time they meet."""
    u = np.asarray(scenario.uav_start[0, 2:])
    m, s, t_a = np.asarray(draws.miss[0]), float(draws.speed[0]), float(draws.anchor_time[0])
    m_hat = m / np.linalg.norm(m)
    b = u @ m_hat
    out = []
    for lam in (-b + math.sqrt(b * b - u @ u + s * s), -b - math.sqrt(b * b - u @ u + s * s)):
        w = u + lam * m_hat  # the intruder's velocity s·(sin ψ, cos ψ)
        out.append((math.atan2(w[0], w[1]) % (2 * math.pi), t_a - np.linalg.norm(m) / lam))
    return out


def test_the_search_finds_the_closed_form_worst_heading():
    setup = Setup(scenario=LINE, planner=PlannerConfig(name="straight"))
    fcfg = FalsifyConfig(search=("heading",), target=0.0, iterations=40, temperature=0.02, starts=1, aim_steps=0)
    index = jnp.arange(1)
    z, opt = start_chains(setup, fcfg, KEY, index)
    scenario, draws = sample_encounter(jax.random.split(KEY)[0], LINE, 0)
    run = jax.jit(lambda z, o: search_step(setup, fcfg, KEY, index, z, o))
    for _ in range(fcfg.iterations):
        ev, z, opt = run(z, opt)
    arrival = 2 * np.linalg.norm(scenario.uav_goal[0] - scenario.uav_start[0, :2]) / 20.0
    headings = [psi for psi, t in _worst_headings(scenario, draws) if 0 < t < min(arrival, LINE.horizon * LINE.dt)]
    assert headings
    found = float(z.heading[0, 0]) % (2 * math.pi)
    error = min(abs((found - psi + math.pi) % (2 * math.pi) - math.pi) for psi in headings)
    assert math.degrees(error) < 1.0, (math.degrees(found), np.degrees(headings))
    assert float(ev.horizontal[0]) < 15.0  # on the step grid of 0.5 s at 60 m/s closing: within half a step


def test_failures_replay_exactly_with_the_eval_and_resume(tmp_path):
    from omegaconf import OmegaConf

    from uavjax.app.eval_job import build_setup, evaluate_run

    fcfg = FalsifyConfig(starts=4, iterations=2, budget_s=0, rounds=2, likelihood_weight=1e-3, explain=0,
                         monte_carlo=False)
    first = falsify(STRAIGHT, fcfg, 0, tmp_path, progress=False, plot=True)
    assert first["methods"]["gradient"]["rounds"] == 2
    # a rerun with a larger budget resumes: the first rounds are not computed again
    folder = tmp_path / "search-gradient"
    before = sorted(p.name for p in folder.glob("round-*.npz"))
    stamps = {p: p.stat().st_mtime_ns for p in folder.glob("round-*.npz")}
    again = search(STRAIGHT, dataclasses.replace(fcfg, rounds=3), "gradient", 0, folder, resume=True)
    assert again["rounds"] == 3 and again["evaluations"] == 3 * fcfg.starts
    assert all(p.stat().st_mtime_ns == t for p, t in stamps.items())
    fresh = search(STRAIGHT, dataclasses.replace(fcfg, rounds=3), "gradient", 0, tmp_path / "fresh")
    for k in ("index", "closest", "draw_heading"):
        np.testing.assert_array_equal(again["failures"][k], fresh["failures"][k])
    assert before
    import csv

    rows = list(csv.DictReader(open(tmp_path / "failures.csv")))
    assert rows and all(r["cause"] == "no_avoidance" for r in rows)
    assert (tmp_path / "falsify.png").exists()
    scen = dataclasses.replace(SMALL, family="bundle", bundle=str(tmp_path / "failures.npz"))
    cfg = OmegaConf.create({"scenario": dataclasses.asdict(scen), "planner": {"name": "straight"}, "adsb": {},
                            "tracking": {}, "safety": {}, "seed": 0})
    setup = build_setup(cfg)
    out = evaluate_run(setup, len(rows), 0, tmp_path / "replay", progress=False, plot=False)
    assert out["scenarios_with_nmac"] == len(rows)  # every failure is one again
    replay = list(csv.DictReader(open(tmp_path / "replay" / "scenarios.csv")))
    for r, e in zip(rows, replay):
        assert abs(float(r["min_horizontal_m"]) - float(e["min_horizontal_m"])) <= 1e-4 * float(r["min_horizontal_m"])
    # the searched ADS-B noise travels in the bundle
    data = np.load(tmp_path / "failures.npz")
    assert "report_noise" in data.files
    one = bundled(jax.random.split(KEY)[0], scen, 0)
    np.testing.assert_array_equal(one.report_noise, data["report_noise"][0])
    assert int(one.index) == int(data["index"][0])
    with pytest.raises(SystemExit):  # another seed is another encounter: refused, not replayed wrongly
        build_setup(OmegaConf.merge(cfg, {"seed": 1}))


def _row(**kw):
    return {"at_step": 10, "intruder": 0, "beyond": False, "outside": False, "violation": 0.0, **kw}


def test_causes_follow_what_the_pipeline_knew():
    relax = Setup(scenario=SMALL, planner=PlannerConfig(name="relax"))
    assert cause_of(_row(), STRAIGHT)[0] == "no_avoidance"
    assert cause_of(_row(beyond=True, outside=True), relax)[0] == "lookahead"
    assert cause_of(_row(outside=True, violation=3.0), relax)[0] == "tracking"
    assert cause_of(_row(violation=3.0), relax)[0] == "plan_violated"
    assert cause_of(_row(), relax)[0] == "between_steps"


def _one_vehicle(moving=()):
    vehicle = verify.Vehicle(initial_state=np.array([0.0, 0.0, 10.0, 0.0]), goal=np.array([200.0, 0.0]), mass=1.0,
                             v_max=20.0, f_max=5.0, goal_tolerance=5.0, waypoints=np.zeros((0, 2)))
    return verify.Problem(dim=2, dt=1.0, horizon=30, position_min=np.array([-500.0, -500.0]),
                          position_max=np.array([500.0, 500.0]), vehicles=(vehicle,), static_boxes=(), popups=(),
                          moving_boxes=moving, vehicle_separation=10.0, corner_margin=0.0, fuel_weight=1e-3)


def test_scip_tells_an_unavoidable_encounter_from_a_planner_failure(tmp_path):
    controls = np.zeros((1, 30, 2))  # coasting east at 10 m/s: never reaches the goal in time
    idle = verify.Plan(states=np.asarray(verify.simulate(_one_vehicle(), controls), float), controls=controls)
    # a box that sits on the UAV for the whole horizon: nothing avoids it
    t = np.arange(31)
    on_it = verify.MovingBox(np.stack([10.0 * t, 0 * t], -1).astype(float), np.full((31, 2), 400.0), None)
    for moving, cause in (((on_it,), "unavoidable"), ((), "planner")):
        path = tmp_path / f"{cause}.bundle.json"
        verify.save_bundle(path, _one_vehicle(moving), idle)
        assert decide(path, 20.0)[0] == cause
        assert decide(path, 20.0)[0] == cause  # the second time from the file beside the bundle
        assert path.with_suffix(".cause.json").exists()


def test_the_flags_say_where_the_intruder_was_against_the_plans_box():
    from types import SimpleNamespace

    from uavjax.studies.falsify import _against_plan

    setup = Setup(scenario=SMALL, planner=PlannerConfig(name="relax", step=5))
    truth = np.zeros((SMALL.horizon + 1, 2, 6))
    truth[20, 0, :3] = [100.0, 0.0, 50.0]  # step 20 = plan step 4
    scenario = SimpleNamespace(intruder=jnp.asarray(truth))
    centre = np.zeros((2, 9, 3))
    centre[0, 4] = [90.0, 0.0, 50.0]
    half = np.full((2, 9, 3), 20.0)
    planned = lambda known=(True, True), until=8: SimpleNamespace(
        intruder_centre=jnp.asarray(centre), intruder_half=jnp.asarray(half), known=jnp.asarray(known),
        until=jnp.asarray(until), plan=SimpleNamespace(violation=jnp.asarray(0.5)))
    flags = lambda p, t=20: tuple(bool(x) for x in _against_plan(setup, scenario, p, t, 0)[:2])
    assert flags(planned()) == (False, False)  # inside the box it avoided
    assert flags(planned(known=(False, True))) == (True, False)  # not tracked when the plan was made
    assert flags(planned(until=3)) == (False, True)  # past the boxes' last counted step
    half[0, 4, 0] = 5.0  # the box too small: 10 m east of it
    assert flags(planned()) == (True, False)


def test_bad_falsify_settings_are_one_line_errors(capsys, monkeypatch):
    from uavjax.app.cli import _precheck

    monkeypatch.setattr("sys.argv", ["uavjax", "falsify"])
    for override, field in (("falsify.failure=crash", "falsify.failure"), ("falsify.starts=0", "falsify.starts"),
                            ("falsify.search=[wind]", "falsify.search"), ("scenario=replay", "scenario.family"),
                            ("falsify.gradient=full planner=choice", "falsify.gradient"),
                            ("falsify.method=newton", "falsify.method"), ("falsify.elite=1.5", "falsify.elite")):
        with pytest.raises(SystemExit) as e:
            _precheck(override.split(), "falsify")
        assert e.value.code == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("uavjax falsify: error:") and field in err and "\n" not in err, err
