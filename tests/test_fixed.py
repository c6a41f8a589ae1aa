"""The fixed-choice LP (`uavjax.plan.fixed`), its interior-point solve (`uavjax.plan.interior`)
and the planner built on them (`uavjax.plan.choice`) against SCIP: the same MILP with every
discrete choice fixed, and the exact check."""

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import verify
from uavjax.plan import choice, fixed, interior, relax, violations
from uavjax.plan.convert import lookahead_steps, to_problem
from uavjax.plan.pipeline import run_batch
from uavjax.sim.scenario import ScenarioConfig
from uavjax.sim.setup import PlannerConfig, Setup
from verify.instances import crossing
from verify.milp import Formulation, build

SOLVER = interior.InteriorConfig(iterations=30)
WARM = dataclasses.replace(SOLVER, iterations=12)  # from another LP's point
SEEDS = (0, 1, 2, 3)
PER_INSTANCE = 50


def scip_fixed(problem, margin: float):
    """SCIP's optimum (or None: infeasible) of the problem's MILP with every binary fixed
    to a choice, every safety row tightened by `margin` (verify's own tightening): a
    function of the choice, on one model built once."""
    milp = build(problem, Formulation(big_m=1e4, reach=False, cuts=False, arrival="per_step", tighten=margin,
                                      arrival_first=False))
    s = milp.scip
    s.hideOutput()
    pairs = list(zip(*np.triu_indices(len(problem.vehicles), 1)))

    def fix(var, value):
        s.chgVarLb(var, value)
        s.chgVarUb(var, value)

    def optimum(c: fixed.Choice):
        box, pair, arrival, speed, visit = (np.asarray(x) for x in (c.box_face, c.separation_face, c.arrival,
                                                                    c.speed_face, c.visit))
        s.freeTransform()
        for (v, n, t), faces in milp.faces.items():
            for face, b, _ in faces:
                fix(b, float(face == box[v, n, t - 1]))
        for (i, j, t), faces in milp.separations.items():
            for face, b, _ in faces:
                fix(b, float(face == pair[pairs.index((i, j)), t - 1]))
        for v, row in enumerate(milp.arrival):
            for t, b in enumerate(row):
                fix(b, float(t == arrival[v]))
        for (v, t), zs in milp.min_speed.items():
            for h, z in zs:
                fix(z, float(t < arrival[v] and h == speed[v, t - 1]))
        for (v, w), visits in milp.visits.items():
            for t, u in visits:
                fix(u, float(t == visit[v, w]))
        s.optimize()
        return s.getObjVal() if s.getStatus() == "optimal" else None

    return optimum


def perturbed(cfg, inst, states, arrival, rng, n):
    """n choices near the plan's: its own, and with the arrival moved, box faces and
    separation faces flipped at random steps, waypoints visited a step off (so that some
    are infeasible)."""
    d = cfg.dim
    base = choice.choice_of(cfg, inst, jnp.asarray(states[..., :d]), jnp.asarray(states[..., d:]), arrival)
    out = [base]
    for _ in range(n - 1):
        box = np.array(base.box_face)
        flips = rng.random(box.shape) < rng.choice([0.0, 0.0, 0.003, 0.01])
        box[flips] = rng.integers(0, 2 * d, size=flips.sum())
        pair = np.array(base.separation_face)
        flips = rng.random(pair.shape) < 0.01
        pair[flips] = rng.integers(0, 2 * d, size=flips.sum())
        late = np.minimum(np.asarray(arrival) + rng.integers(0, 4, size=len(arrival)), cfg.horizon)
        visit = np.clip(np.asarray(base.visit) + rng.choice([0, 0, 0, -1, 1], size=base.visit.shape), 1, cfg.horizon)
        out.append(fixed.Choice(jnp.asarray(box), jnp.asarray(pair), jnp.asarray(late, jnp.int32), base.speed_face,
                                jnp.asarray(visit, jnp.int32), jnp.asarray(late, jnp.int32)))
    return out


def with_waypoint(problem):
    """The problem with its first vehicle through a waypoint 60 m to the right of its
    straight route, a third of the way along (clear of the boxes in `crossing`'s seeds 1 and 3)."""
    v = problem.vehicles[0]
    start, goal = v.initial_state[:2], v.goal
    left = np.array([-(goal - start)[1], (goal - start)[0]]) / np.linalg.norm(goal - start)
    point = start + 0.3 * (goal - start) - 60.0 * left
    assert not any(np.all((point > b.lo - 20) & (point < b.hi + 20)) for b in problem.static_boxes)
    return dataclasses.replace(problem, vehicles=(dataclasses.replace(v, waypoints=point[None]),) + problem.vehicles[1:])


@pytest.fixture(scope="module")
def reference():
    """Per instance: the problem, its Instance, choices near SCIP's optimal plan and near
    the planner's guides, and SCIP's fixed-choice optima with and without the margin."""
    rng = np.random.default_rng(0)
    cases = []
    for seed in SEEDS:
        problem = crossing(seed, n_vehicles=2)
        if seed % 2:  # the first vehicle through a waypoint off its route
            problem = with_waypoint(problem)
        cfg = relax.config_for(problem)
        inst = jax.tree_util.tree_map(jnp.asarray, relax.from_problem(problem, n_waypoints=1))
        best = verify.solve(verify.build(problem), verify.Limits(time_limit=60.0, gap=0.0)).plan
        choices = perturbed(cfg, inst, best.states, best.arrival_step, rng, PER_INSTANCE)
        planned, exact = scip_fixed(problem, SOLVER.margin), scip_fixed(problem, 0.0)
        cases += [(problem, cfg, inst, c, planned(c), exact(c)) for c in choices]
    return cases


def test_fixed_choice_lp_matches_scip_with_every_choice_fixed(reference):
    problem, cfg, inst, _, _, _ = reference[0]
    stacked = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[c for _, _, _, c, _, _ in reference])
    insts = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[i for _, _, i, _, _, _ in reference])

    @jax.jit
    def run(insts, choices):
        forces, last = jax.vmap(lambda i, c: interior.iterate(cfg, SOLVER, i, c))(insts, choices)
        # warm: every choice from the last point of its instance's first choice (SCIP's optimal one)
        first = np.arange(len(reference)) // PER_INSTANCE * PER_INSTANCE
        before = jax.tree_util.tree_map(lambda a: a[first], last)
        warm = jax.vmap(lambda i, c, w: interior.iterate(cfg, WARM, i, c, warm=w)[0])(insts, choices, before)
        residual = lambda f: jax.vmap(lambda i, c, f: fixed.residual(cfg, i, c, f))(insts, choices, f)
        return forces, residual(forces), warm, residual(warm)

    cold, cold_residual, warm, warm_residual = run(insts, stacked)
    for forces, residual in ((cold, cold_residual), (warm, warm_residual)):
        _agrees_with_scip(reference, np.asarray(forces), np.asarray(residual))


def _agrees_with_scip(reference, forces, residual):
    agree = feasible = 0
    for (problem, _, _, c, planned, exact), f, r in zip(reference, forces, residual):
        if exact is None:  # no plan meets the choice: ours cannot claim one does
            assert r > 0
            continue
        if planned is None:
            continue  # feasible only without the margin: ours may go either way
        feasible += 1
        cost = float(np.sum(np.asarray(c.arrival))) + problem.fuel_weight * float(np.sum(np.abs(f)))
        if r <= 0:
            assert cost >= exact - 1e-6 * abs(exact)  # a plan that meets the choice costs at least its optimum
        agree += r <= 0 and abs(cost - planned) <= 1e-4 * abs(planned)
    infeasible = sum(exact is None for *_, exact in reference)
    assert infeasible >= 20 and feasible >= 80, (infeasible, feasible)  # both kinds are drawn
    assert agree >= 0.99 * feasible, (agree, feasible)


def test_each_vehicle_alone_stays_separated_whatever_the_other_does():
    """`choice._alone`: in the rounds each other vehicle is a box of half the separation
    about the pair's midpoint on the last path. Read off that path, the two vehicles' faces
    are opposite, so any positions outside the box on their faces are separated; a padded
    vehicle's pairs count nowhere, and the pairs count at every step."""
    p = crossing(0, n_vehicles=3)
    cfg = dataclasses.replace(relax.config_for(p), moving_steps=4)
    inst = relax.from_problem(p, n_vehicles=4)  # vehicle 3: padding
    C, T, d, I = 4, cfg.horizon, cfg.dim, inst.moving_lo.shape[0]
    rng = np.random.default_rng(0)
    positions = jnp.asarray(rng.uniform(-200, 200, (C, T + 1, d)))
    own_cfg, own = choice._alone(cfg, inst, positions)
    faces = [choice.choice_of(own_cfg, jax.tree_util.tree_map(lambda a: a[c], own), positions[c : c + 1],
                              jnp.zeros((1, T + 1, d)), jnp.array([T])).box_face[0, -(C - 1):] for c in range(C)]
    half = float(inst.separation) / 2
    for i in range(C):
        others = [j for j in range(C) if j != i]
        assert np.all(np.asarray(own.moving_until[i, I:]) == T) and own_cfg.moving_steps is None
        np.testing.assert_array_equal(own.moving_active[i, I:], [i < 3 and j < 3 for j in others])
        for slot, j in enumerate(others):
            face_i = np.asarray(faces[i][slot])
            face_j = np.asarray(faces[j][[k for k in range(C) if k != j].index(i)])
            assert np.all(face_i // 2 == face_j // 2) and np.all(face_i % 2 != face_j % 2)
            # new positions anywhere outside the box on the chosen faces
            centre = np.asarray(positions[i] + positions[j])[1:] / 2
            axis, up = face_i // 2, np.where(face_i % 2 == 1, 1.0, -1.0)
            q_i = centre + rng.uniform(-300, 300, centre.shape)
            q_j = centre + rng.uniform(-300, 300, centre.shape)
            steps = np.arange(T)
            q_i[steps, axis] = centre[steps, axis] + up * (half + rng.uniform(0, 50, T))
            q_j[steps, axis] = centre[steps, axis] - up * (half + rng.uniform(0, 50, T))
            assert np.all(np.max(np.abs(q_i - q_j), -1) >= 2 * half - 1e-9)


def test_rows_are_the_dense_operator_and_the_newton_matrix_is_its_gram():
    cfg = relax.config_for(crossing(0, n_vehicles=3))
    cfg = dataclasses.replace(cfg, dim=3, horizon=6, formation=True)
    x = np.random.default_rng(1).normal(size=(3, 6, 3))
    normals = verify.kinematics.hgon(cfg.vehicle.n_faces)
    slowest = normals[np.random.default_rng(3).integers(0, cfg.vehicle.n_faces, (3, 6))]
    rows = fixed.rows(cfg, jnp.asarray(x), jnp.asarray(slowest))
    _, g = violations.response(cfg)
    f = np.einsum("ts,csk->ctk", np.linalg.inv(g[1:, :, 0]), x)  # x: the forced positions
    v = np.einsum("ts,csk->ctk", g[1:, :, 1], f)
    np.testing.assert_allclose(rows["control"], f, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(rows["speed"], v[..., :2] @ normals.T, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(rows["min_speed"], np.sum(v[..., :2] * slowest, -1), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(rows["climb"], v[..., 2], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(rows["separation"], x[[0, 0, 1]] - x[[1, 2, 2]], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(rows["formation"][1:], x[1:] - x[:1], rtol=1e-9, atol=1e-9)
    layout, dense = fixed.layout(cfg, 3), fixed._dense(cfg, 3, slowest)
    assert np.allclose(np.linalg.norm(dense * layout.scale[:, None], axis=1)[np.any(dense, 1)], 1.0)
    # the interior point's Newton matrix from the rows' structure: Aᵀ diag(w) A of the dense A
    w = np.random.default_rng(2).random(dense.shape[0])
    newton = interior.gram(cfg, 3, interior._blocks(layout, jnp.asarray(w)), jnp.asarray(slowest))
    np.testing.assert_allclose(newton, dense.T @ (w[:, None] * dense), rtol=1e-10, atol=1e-8)


def test_planner_plans_a_3d_formation_past_a_box_and_through_a_waypoint_as_scip_does():
    """The other shape: 3-D, a pair held in formation, a box across the first one's route,
    a waypoint 8 m above the second one's (measured: 1.5e-5 above SCIP's optimum; at 15 m
    above, 14 %: it arrives a step late). Before a formation's vehicles took their plans
    from one round, the waypoint made them mix two rounds' plans into an infeasible one."""
    from test_verify import problem, vehicle

    pair = problem([vehicle((0, 0, 10), (10, 0, 0), (80, 0, 10), waypoints=np.zeros((0, 3))),
                    vehicle((0, 12, 10), (10, 0, 0), (80, 12, 10), waypoints=np.array([[60.0, 12.0, 18.0]]))], 9,
                   boxes=[((35, -20, 0), (45, 2, 30))],
                   dim=3, position_min=np.array([-100.0, -100.0, 0.0]), position_max=np.array([100.0, 100.0, 50.0]))
    p = dataclasses.replace(pair, formation=verify.Formation(np.array([[0.0, 0.0, 0.0], [0.0, 12.5, 0.0]]), "fixed", 0.2))
    out = choice.plan_batch(relax.config_for(p), choice.ChoiceConfig(), relax.stack([relax.from_problem(p)]),
                            jax.random.key(0))
    one = relax.take(out.plan, 0)
    exact = verify.check(p, verify.Plan(np.asarray(one.states), np.asarray(one.controls)))
    assert exact.feasible and bool(out.feasible[0])
    optimum = verify.solve(verify.build(p), verify.Limits(time_limit=60.0, gap=0.0)).objective
    assert optimum - 1e-6 <= float(exact.cost) <= optimum * (1 + 1e-3)  # measured: 7e-6 above


def test_planner_visits_waypoints_as_scip_does():
    """2-D, each vehicle its own LP in the rounds: a first vehicle through a waypoint off its
    route, its plan flagged feasible exactly when the exact check passes it, near SCIP's
    optimum (measured: 0.01 % and 2.9 % above)."""
    problems = [with_waypoint(crossing(seed, n_vehicles=2)) for seed in (1, 3)]
    out = choice.plan_batch(relax.config_for(problems[0]), choice.ChoiceConfig(),
                            relax.stack([relax.from_problem(p) for p in problems]), jax.random.key(0))
    for i, p in enumerate(problems):
        one = relax.take(out.plan, i)
        exact = verify.check(p, relax.to_plan(one, relax.from_problem(p), p))
        assert exact.feasible and bool(out.feasible[i]), exact.violations[:3]
        optimum = verify.solve(verify.build(p), verify.Limits(time_limit=60.0, gap=0.0)).objective
        assert optimum - 1e-6 <= float(exact.cost) <= 1.05 * optimum, (float(exact.cost), optimum)


def test_planner_choice_in_the_pipeline_flies_plans_that_pass_the_exact_check():
    """`uavjax eval planner=choice`: each scenario's plan, mapped onto the problem the eval
    certifies (`to_problem`, boxes grown by the tracker's 2σ), passes the exact check
    wherever the planner calls it feasible, and the flight follows it."""
    scenario = ScenarioConfig(horizon=30, airspace=(900.0, 900.0, 300.0), n_uavs=(2, 2), n_intruders=(1, 2),
                              n_boxes=(1, 2), n_popups=(0, 1), box_size=(60.0, 150.0))
    setup = Setup(scenario=scenario, planner=PlannerConfig(name="choice", step=3, lookahead=15.0))
    out = jax.device_get(run_batch(setup, jax.random.key(5), 0, 4))
    until = lookahead_steps(setup.scenario, 3, 15.0)
    feasible = 0
    for i in range(4):
        one = relax.take(out, i)
        pl = one.planned
        p = to_problem(setup, one.scenario, (pl.intruder_centre, pl.intruder_half), 3, pl.known, until)
        exact = verify.check(p, relax.to_plan(pl.plan, pl.instance, p))
        if float(pl.plan.violation) <= 0.0:
            assert exact.feasible, exact.violations[:3]
            assert abs(float(exact.cost) - float(pl.plan.cost)) <= 1e-6 * float(exact.cost)
            feasible += 1
    assert feasible >= 2, feasible
    np.testing.assert_allclose(out.flight.states[:, :, ::3], out.planned.plan.states, rtol=1e-5, atol=1e-2)


def test_float32_plans_at_the_eval_scale_with_padded_vehicles_do_not_stall():
    """An eval encounter (2 UAVs, 3-D, 30 plan steps of 5 s over 2.5 km; its bundle) padded
    to 5 vehicles, as the eval pads, in float32, as the eval plans: the Newton matrix's
    Cholesky broke down there (without the pivot floor: cost 60, both UAVs arriving at
    the horizon, where SCIP proves 28), and the rounds stalled."""
    p, _ = verify.load_bundle(Path(__file__).parent / "data" / "eval_two_uavs.bundle.json")
    optimum = verify.solve(verify.build(p), verify.Limits(time_limit=60.0, gap=1e-4)).objective
    with jax.enable_x64(False):
        inst = relax.from_problem(p, n_vehicles=5, n_moving=len(p.moving_boxes))
        inst = jax.tree_util.tree_map(lambda a: a.astype(np.float32) if a.dtype == np.float64 else a, inst)
        out = choice.plan_batch(relax.config_for(p), choice.ChoiceConfig(), relax.stack([inst]), jax.random.key(0))
        one = relax.take(out.plan, 0)
    assert one.states.dtype == np.float32
    plan = verify.Plan(np.asarray(one.states[:2], float), np.asarray(one.controls[:2], float))
    assert bool(out.feasible[0]) and verify.check(p, plan).feasible
    assert float(one.cost) <= 1.2 * optimum, (float(one.cost), optimum)  # measured: 30.0 against 28.0


@pytest.mark.parametrize("rate", [0.6, 1.25])
def test_a_warped_path_flies_the_same_track_at_rate_times_its_speed_and_holds_at_its_end(rate):
    """A re-plan's slower and faster paths (`choice._warped`) against the closed form of a
    path at constant velocity: positions p0 + rate·v·t, velocity rate·v, held at the path's
    last position once its time rate·t passes the horizon."""
    T, dt = 10, 5.0
    p0, v = np.array([[-1000.0, 200.0]]), np.array([[25.0, -10.0]])
    t = np.arange(T + 1.0)[None, :, None]
    states = np.concatenate([p0[:, None] + v[:, None] * dt * t, np.broadcast_to(v[:, None], (1, T + 1, 2))], -1)
    got = np.asarray(choice._warped(dataclasses.make_dataclass("Cfg", ["dim", "horizon"])(2, T), states, rate))
    at = np.minimum(rate * t, T)
    np.testing.assert_allclose(got[..., :2], p0[:, None] + v[:, None] * dt * at, rtol=1e-12)
    np.testing.assert_allclose(got[..., 2:], np.where(rate * t < T, rate * v[:, None], 0.0), rtol=1e-12)


def test_bad_settings_name_the_field():
    with pytest.raises(ValueError, match="interior.iterations"):
        interior.InteriorConfig(iterations=0)
    with pytest.raises(ValueError, match="choice.starts"):
        choice.ChoiceConfig(starts=0)
    with pytest.raises(ValueError, match=r"choice.keep: must be in \[1, starts = 2\]"):
        choice.ChoiceConfig(starts=2, keep=3)
    with pytest.raises(ValueError, match="choice.soft"):
        choice.ChoiceConfig(pull=10.0, soft=50.0)
    with pytest.raises(ValueError, match="choice.round_iterations"):
        choice.ChoiceConfig(round_iterations=0)
    with pytest.raises(ValueError, match="interior.warm_floor"):
        interior.InteriorConfig(warm_floor=0.0)
    with pytest.raises(ValueError, match="choice.static_weight: must be >= 1"):
        choice.ChoiceConfig(static_weight=0.5)
    with pytest.raises(ValueError, match="choice.replan_starts: must be >= 1"):
        choice.ChoiceConfig(replan_starts=0)
    with pytest.raises(ValueError, match="choice.replan_rates: must all be > 0"):
        choice.ChoiceConfig(replan_rates=(0.8, 0.0))
    with pytest.raises(ValueError, match="planner.truth: the true intruder paths are planner=choice's"):
        PlannerConfig(name="relax", replan=5.0, truth=True)
    with pytest.raises(ValueError, match="planner.replan: planner.truth is a closed loop"):
        PlannerConfig(name="choice", truth=True)
