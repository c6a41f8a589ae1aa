"""The relaxation against the verifier: the same constraints (JAX violation = the exact
check's largest excess), relaxed plans repair into exactly feasible ones, gradients
against central finite differences, reproducible restarts."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_fixed import with_waypoint
from test_verify import LINE, cruise, problem, vehicle

import verify
from uavjax.plan import relax as R
from uavjax.plan.sensitivity import separation_sensitivity, tracked_boxes
from uavjax.plan.starts import _beside
from uavjax.sim.dynamics import discretize, rollout
from verify.instances import crossing


def jax_violation(p, plan):
    cfg = R.config_for(p)
    inst = jax.tree_util.tree_map(jnp.asarray, R.from_problem(p))
    return float(R.violation(cfg, inst, jnp.asarray(plan.states), jnp.asarray(plan.controls)))


def exact_excess(p, plan):
    v = verify.check(p, plan).violations
    return max((x.amount for x in v), default=0.0)


def hand_built():
    box = dataclasses.replace(LINE, static_boxes=(verify.Box(np.array([25.0, -5]), np.array([35.0, 5])),))
    yield "box", box, cruise(box)
    center = np.full((5, 2), 500.0)
    center[3] = (31.0, 1.0)
    moving = dataclasses.replace(LINE, position_max=np.array([600.0, 600.0]),
                                 moving_boxes=(verify.MovingBox(center, np.full((5, 2), 4.0)),))
    yield "moving", moving, cruise(moving)
    ended = dataclasses.replace(moving, moving_boxes=(verify.MovingBox(center, np.full((5, 2), 4.0), until=2),))
    yield "moving_ended", ended, cruise(ended)
    plan = cruise(LINE)
    fast = plan.controls.copy()
    fast[0, 0] = (9.0, 0.0)
    fast[0, 1] = (-9.0, 0.0)
    speedy = verify.Plan(verify.simulate(LINE, fast).astype(float), fast)
    slow_v = dataclasses.replace(LINE.vehicles[0], v_max=18.0)
    yield "speed", dataclasses.replace(LINE, vehicles=(slow_v,)), speedy
    pair = problem([vehicle((0, 0), (10, 0), (40, 0)), vehicle((0, 12), (10, 0), (40, 12))], 4, vehicle_separation=15.0)
    yield "separation", pair, cruise(pair)
    off = np.array([[0.0, 0.0], [0.0, 12.5]])
    formed = dataclasses.replace(pair, vehicle_separation=10.0, formation=verify.Formation(off, "fixed", 0.2))
    yield "formation", formed, cruise(formed)
    missed = dataclasses.replace(LINE, vehicles=(dataclasses.replace(LINE.vehicles[0], waypoints=np.array([[25.0, 7.0]])),))
    yield "waypoint", missed, cruise(missed)  # nearest at steps 2 and 3: 5 m along, 7 across
    met = dataclasses.replace(LINE, vehicles=(dataclasses.replace(LINE.vehicles[0], waypoints=np.array([[21.0, 1.5]])),))
    yield "feasible", met, cruise(met)


@pytest.mark.parametrize("name, p, plan", list(hand_built()), ids=[c[0] for c in hand_built()])
def test_jax_violation_equals_the_exact_checks_largest_excess(name, p, plan):
    exact = exact_excess(p, plan)
    assert (exact > 0) == (name not in ("feasible", "moving_ended"))
    assert jax_violation(p, plan) == pytest.approx(exact, abs=1e-9)


# one relaxation shape for the rest of the module (it compiles once)
CFG = {}  # the defaults: a cut-down schedule leaves 0.1-2 m of violation here
PROBLEMS = [crossing(seed, n_vehicles=2, horizon=18, n_boxes=3) for seed in range(4)]
PROBLEMS[1::2] = [with_waypoint(p) for p in PROBLEMS[1::2]]  # the relaxation visits waypoints too


@pytest.fixture(scope="module")
def relaxed():
    cfg = R.config_for(PROBLEMS[0], **CFG)
    instances = R.stack([R.from_problem(p, n_waypoints=1) for p in PROBLEMS])
    return cfg, instances, R.relax_batch(cfg, instances, jax.random.key(0))


def test_violation_free_relaxed_plans_repair_to_exactly_feasible_ones(relaxed):
    _, instances, out = relaxed
    clean = 0
    for i, p in enumerate(PROBLEMS):
        one = R.take(out, i)
        plan = R.to_plan(one, R.take(instances, i), p)
        # the relaxation's own verdict agrees with the exact check up to float rounding
        assert float(one.violation) == pytest.approx(exact_excess(p, plan), abs=1e-6)
        if float(one.violation) == 0:
            clean += 1
            repaired, why = verify.repair(p, plan)
            assert repaired is not None, why
            exact = verify.check(p, repaired)
            assert exact.feasible and exact.arrival_step == tuple(int(a) for a in one.arrival_step)
    assert clean >= 2  # the test above tested something


def test_certified_plan_scores_zero_jax_violation():
    p = PROBLEMS[0]
    plan, _ = verify.repair(p, verify.solve(verify.build(p), verify.Limits(gap=0.0)).plan)
    assert verify.certify(p, plan).verdict == "certified"
    assert jax_violation(p, plan) <= 1e-9


def test_restarts_and_seeds_are_reproducible(relaxed):
    cfg, instances, out = relaxed
    again = R.relax_batch(cfg, instances, jax.random.key(0))
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(again)))
    inst = jax.tree_util.tree_map(lambda a: jnp.asarray(a[0]), instances)
    w0, w1 = R.initial(cfg, inst, jax.random.key(0)), R.initial(cfg, inst, jax.random.key(1))
    assert np.array_equal(w0[0], w1[0]) and not np.array_equal(w0[1:], w1[1:])


def test_separation_gradient_through_the_tracker_matches_central_differences():
    from uavjax.sim.tracking import TrackerConfig

    p = crossing(2, n_vehicles=1, horizon=12, n_boxes=1)
    cfg = R.config_for(p, restarts=1, arrival_offsets=(0, 2), iterations=40)
    inst = jax.tree_util.tree_map(jnp.asarray, R.from_problem(p))
    intruder = jnp.asarray(p.moving_boxes[0].center)
    key, tracker = jax.random.key(0), TrackerConfig(accel_psd_h=0.5)
    error = jnp.array([[1.0, -0.5], [0.3, 0.8]])
    kw = {"tracker": tracker, "report_error": error, "vel_sigma": 0.5}
    sensitivity = jax.jit(lambda s, g: separation_sensitivity(cfg, inst, key, intruder, s, g, 30.0, **kw))
    value, grads = sensitivity(1.0, 8.0)
    f = lambda s, g: sensitivity(s, g)[0]  # the same compiled function for the differences
    h = 1e-5
    fd = ((f(1 + h, 8.0) - f(1 - h, 8.0)) / (2 * h), (f(1.0, 8 + h) - f(1.0, 8 - h)) / (2 * h))
    assert np.isfinite(float(value)) and all(np.isfinite(float(g)) for g in grads)
    for g, ref in zip(grads, fd):
        assert abs(float(g)) > 1e-3  # the plan really depends on both
        assert float(g) == pytest.approx(float(ref), rel=1e-3)
    # the box the planner saw: the filter's prediction from one report, 30 m + 2σ, σ growing
    centre, half = tracked_boxes(cfg, tracker, intruder, error, 8.0, 0.5, 30.0)
    np.testing.assert_allclose(centre[0], intruder[0] + 8.0 * error[0], atol=0.05)  # the prior is centred on it
    posterior = (1 / tracker.init_pos_sigma**2 + 1 / 8.0**2) ** -0.5  # the first update, in closed form
    np.testing.assert_allclose(half[0], 30.0 + 2 * posterior, rtol=1e-3)
    assert np.all(np.diff(half[:, 0]) > 0)


def test_unsupported_problems_are_refused_with_the_field():
    with_waypoint = dataclasses.replace(LINE, vehicles=(dataclasses.replace(LINE.vehicles[0],
                                                                            waypoints=np.array([[10.0, 0]])),))
    with pytest.raises(ValueError, match="waypoints"):
        R.from_problem(with_waypoint, n_waypoints=0)
    mixed = problem([vehicle((0, 0), (10, 0), (40, 0)), vehicle((0, 20), (10, 0), (40, 20), v_max=30.0)], 4)
    with pytest.raises(ValueError, match=r"vehicles\[1\]\.v_max"):
        R.config_for(mixed)
    with pytest.raises(ValueError, match="relax.iterations"):
        R.RelaxConfig(iterations=0)


# ---------------------------------------------------------------- planner=relax in the pipeline


MASKS = {"start": "active", "goal": "active", "formation": "active", "box_lo": "box_active", "box_hi": "box_active",
         "box_from": "box_active", "moving_lo": "moving_active", "moving_hi": "moving_active",
         "moving_until": "moving_active"}


def test_the_scenario_instance_is_the_problem_instance(relax_run):
    from uavjax.plan.convert import lookahead_steps, to_problem

    setup, out = relax_run
    until = lookahead_steps(setup.scenario, 3, 15.0)
    assert until == 5
    counts = np.zeros(3, int)
    for i in range(4):
        one = R.take(out, i)
        pl = one.planned
        p = to_problem(setup, one.scenario, (pl.intruder_centre, pl.intruder_half), 3, pl.known, until)
        assert p.horizon == 10 and p.dt == 3.0
        counts += (len(p.static_boxes), len(p.popups), len(p.moving_boxes))
        ref, got = R.from_problem(p), pl.instance
        for f in dataclasses.fields(R.Instance):
            a, b = np.asarray(getattr(got, f.name)), np.asarray(getattr(ref, f.name))
            if f.name.endswith("active"):  # padding differs, the counts may not
                assert a.sum() == b.sum(), f.name
                continue
            if f.name in MASKS:
                a, b = a[np.asarray(getattr(got, MASKS[f.name]))], b[np.asarray(getattr(ref, MASKS[f.name]))]
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-3, err_msg=f.name)
        # the relaxed plan maps onto the problem's boxes, and its JAX violation is the exact one
        plan = R.to_plan(pl.plan, pl.instance, p)
        np.testing.assert_allclose(float(pl.plan.violation), exact_excess(p, plan), rtol=1e-3, atol=1e-2)
    assert np.all(counts > 0), counts  # every kind of box took part


def test_the_flight_passes_through_the_plan_states(relax_run):
    _, out = relax_run
    flown, plan = out.flight.states, out.planned.plan.states  # (n, C, T+1, 2d), (n, C, T/3+1, 2d)
    np.testing.assert_allclose(flown[:, :, ::3], plan, rtol=1e-5, atol=1e-2)
    np.testing.assert_array_equal(out.flight.controls[:, :, ::3], out.planned.plan.controls)


def test_the_relaxation_needs_no_other_module_to_load_verify_first():
    # verify loads its modules on first use: in a fresh process `verify.constraints` is not
    # there until imported (the warm-start benchmark once failed so)
    import subprocess
    import sys

    code = ("import uavjax.plan.relax as R; from uavjax.plan.violations import response; "
            "from verify.instances import crossing; p = crossing(0); "
            "response(R.config_for(p)); R.from_problem(p)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr


def test_moving_steps_drop_only_steps_no_moving_box_counts():
    base = crossing(2, n_vehicles=2)
    until = 6
    p = dataclasses.replace(base, moving_boxes=tuple(dataclasses.replace(b, until=until) for b in base.moving_boxes))
    inst = R.stack([R.from_problem(p)])
    cut = R.config_for(p, iterations=20, restarts=1, arrival_offsets=(0, 3), moving_steps=until)
    full = dataclasses.replace(cut, moving_steps=None)
    a, b = (R.relax_batch(c, inst, jax.random.key(1)) for c in (cut, full))
    np.testing.assert_allclose(a.controls, b.controls, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(a.violation, b.violation, atol=1e-9)
    # a plan through a moving box at step 3 (counted until step 4): the cut at 4 sees it
    # exactly as the full horizon does; a cut at 2 would not (the contract: until <= cut)
    _, moving, plan = next(x for x in hand_built() if x[0] == "moving")
    moving = dataclasses.replace(moving, moving_boxes=(dataclasses.replace(moving.moving_boxes[0], until=4),))
    inst = jax.tree_util.tree_map(jnp.asarray, R.from_problem(moving))
    states, controls = jnp.asarray(plan.states), jnp.asarray(plan.controls)
    seen = [float(R.violation(R.config_for(moving, moving_steps=k), inst, states, controls)) for k in (None, 4, 2)]
    assert seen[0] > 1 and seen[1] == seen[0] and seen[2] < seen[0]
    with pytest.raises(ValueError, match="relax.moving_steps"):
        R.config_for(p, moving_steps=p.horizon + 1)


def test_without_formations_the_formation_terms_drop_out():
    p = crossing(1, n_vehicles=2)  # no formation
    inst = R.stack([R.from_problem(p)])
    on = R.config_for(p, iterations=20, restarts=1, arrival_offsets=(0, 3))
    off = dataclasses.replace(on, formation=False)
    a, b = (R.relax_batch(c, inst, jax.random.key(2)) for c in (on, off))
    np.testing.assert_array_equal(a.controls, b.controls)
    np.testing.assert_array_equal(a.violation, b.violation)


def test_safety_first_ranks_a_plan_inside_a_box_below_one_that_misses_its_arrival():
    p = next(x[1] for x in hand_built() if x[0] == "box")  # LINE with a box on the line at x = 25..35
    cruising = np.zeros((1, 4, 2))  # through the box (5 m deep at step 3), arrives at T
    braking = cruising.copy()
    braking[0, 0, 0] = -10.0  # never arrives (33 m short) but clear of the box
    # unforce keeps forces at 95 % of f_max: braking leaves 0.5 m/s, x_3 = 10 - 4.75 + 2 * 0.5
    # and an intruder's box 10 m deep about the braking plan at step 3: a static box outranks it
    center = np.full((5, 2), 500.0)
    center[3] = (6.25, 0.0)
    intruded = dataclasses.replace(p, position_max=np.array([600.0, 600.0]),
                                   moving_boxes=(verify.MovingBox(center, np.full((5, 2), 10.0)),))
    for problem_, safety_first, expected_x in ((p, False, 30.0), (p, True, 6.25), (intruded, True, 6.25)):
        cfg = R.config_for(problem_, iterations=1, learning_rate=1e-9, arrival_offsets=(0,), safety_first=safety_first)
        starts = R.unforce(cfg, jnp.asarray(np.stack([cruising, braking])))
        inst = jax.tree_util.tree_map(jnp.asarray, R.from_problem(problem_))
        plan, _ = R.refine(cfg, inst, starts)
        assert float(plan.states[0, 3, 0]) == pytest.approx(expected_x, abs=1e-3)
    assert float(R.box_depths(cfg, inst, plan.states[:, 1:, :2])[1][0]) == pytest.approx(10.0, abs=1e-3)


def test_prediction_tolerance_trades_a_shallow_predicted_depth_for_arriving_but_never_a_static_one():
    cruising = np.zeros((1, 4, 2))  # LINE at 10 m/s: x = 10 k, arrives at T
    braking = cruising.copy()
    braking[0, 0, 0] = -10.0  # never arrives, x_3 = 6.25 (see above)
    centre = np.full((5, 2), 500.0)
    centre[3] = (36.0, 0.0)  # an intruder's box 4 m deep about the cruising plan at step 3
    p = dataclasses.replace(LINE, position_max=np.array([600.0, 600.0]),
                            moving_boxes=(verify.MovingBox(centre, np.full((5, 2), 10.0)),))
    static = next(x[1] for x in hand_built() if x[0] == "box")  # a static box 5 m deep about it instead
    for problem_, tolerance, expected_x in ((p, 0.0, 6.25), (p, 3.9, 6.25), (p, 4.1, 30.0), (static, 100.0, 6.25)):
        cfg = R.config_for(problem_, iterations=1, learning_rate=1e-9, arrival_offsets=(0,), safety_first=True,
                           prediction_tolerance=tolerance)
        inst = jax.tree_util.tree_map(jnp.asarray, R.from_problem(problem_))
        plan, _ = R.refine(cfg, inst, R.unforce(cfg, jnp.asarray(np.stack([cruising, braking]))))
        assert float(plan.states[0, 3, 0]) == pytest.approx(expected_x, abs=1e-3), (tolerance, problem_ is static)
    with pytest.raises(ValueError, match="relax.prediction_tolerance"):
        R.config_for(p, prediction_tolerance=-1.0)


def test_near_term_first_ranks_a_plan_clear_for_now_above_one_in_a_box_now():
    cruising = np.zeros((1, 4, 2))  # LINE at 10 m/s: x = 10 k
    braking = cruising.copy()
    braking[0, 0, 0] = -10.0  # x_1 = 5.25 (see above), then 0.5 m/s
    # an intruder's box 10 m deep about the cruising plan at step 3, another 3 m deep about
    # the braking plan at step 1 (the cruising plan, at x_1 = 10, is 1.75 m outside it)
    far, near = np.full((5, 2), 500.0), np.full((5, 2), 500.0)
    far[3], near[1] = (30.0, 0.0), (5.25, 0.0)
    p = dataclasses.replace(LINE, position_max=np.array([600.0, 600.0]), moving_boxes=(
        verify.MovingBox(far, np.full((5, 2), 10.0)), verify.MovingBox(near, np.full((5, 2), 3.0))))
    inst = jax.tree_util.tree_map(jnp.asarray, R.from_problem(p))
    # alike, the braking plan is the less deep (3 m against 10 m); one step of near term
    # weighs the cruising plan's step-3 depth e^-2 (1.35 m) and the braking plan's step 1 fully
    for near_term, expected_x, depth in ((0.0, 6.25, 3.0), (1.0, 30.0, 10 * np.exp(-2))):
        cfg = R.config_for(p, iterations=1, learning_rate=1e-9, arrival_offsets=(0,), safety_first=True,
                           near_term=near_term)
        plan, _ = R.refine(cfg, inst, R.unforce(cfg, jnp.asarray(np.stack([cruising, braking]))))
        assert float(plan.states[0, 3, 0]) == pytest.approx(expected_x, abs=1e-3)
        assert float(R.box_depths(cfg, inst, plan.states[:, 1:, :2], near_term)[1][0]) == pytest.approx(depth, abs=1e-3)
    # the exact violation is the undiscounted depth whatever the rank
    assert float(plan.violation) == pytest.approx(10.0, abs=1e-3)
    with pytest.raises(ValueError, match="relax.near_term"):
        R.config_for(p, near_term=-1.0)


def test_earliest_arrival_counts_the_climb_limit_and_bounds_the_fastest_flight():
    # 3-D, 5-s plan steps: 295 m across and 95 m down to the goal window takes 2 steps at
    # 35 m/s across but 19 s (4 steps) at 5 m/s down; 2-D (no climb): the horizontal bound
    cfg = R.RelaxConfig(dim=3, dt=5.0, horizon=30)
    start = jnp.array([[0.0, 0.0, 200.0, 0, 0, 0], [0.0, 0.0, 100.0, 0, 0, 0]])
    goal = jnp.array([[300.0, 0.0, 100.0], [300.0, 0.0, 100.0]])
    inst = type("Ends", (), {"start": start, "goal": goal})
    lim = cfg.vehicle
    np.testing.assert_array_equal(R.earliest_arrival(cfg, inst), [4, 2])
    flat = type("Ends", (), {"start": start[:, [0, 1, 3, 4]], "goal": goal[:, :2]})
    np.testing.assert_array_equal(R.earliest_arrival(dataclasses.replace(cfg, dim=2), flat), [2, 2])
    # the guess aimed at the goal never descends faster than the limit, so it arrives no
    # sooner than the bound says
    forces = R.steered(cfg, start[0], goal[0][None], goal[0], cfg.horizon)
    ad, bd = discretize(3, cfg.dt, lim.mass, lim.damping)
    states = rollout(ad, bd, start[0], forces)
    assert float(jnp.min(states[:, 5])) >= lim.vz_min - 1e-4
    inside = jnp.all(jnp.abs(states[:, :3] - goal[0]) <= lim.goal_tolerance, -1)
    assert int(jnp.argmax(inside)) >= int(R.earliest_arrival(cfg, inst)[0])


def test_restarts_one_and_two_pass_the_boxes_in_the_way_on_either_side():
    # vehicle 0 flies at a box 30 m ahead of its start, nearer its left edge than its
    # right; vehicle 1's route crosses no box
    box = ((30.0, -35.0), (90.0, 15.0))
    p = problem([vehicle((0, 0), (10, 0), (200, 0)), vehicle((0, 150), (10, 0), (200, 150))], 30, [box],
                position_min=np.array([-300.0, -300.0]), position_max=np.array([300.0, 300.0]))
    cfg = R.config_for(p, restarts=4)
    inst = jax.tree_util.tree_map(jnp.asarray, R.from_problem(p))
    guesses = [R.initial(cfg, inst, jax.random.key(k)) for k in (0, 1)]
    xy = [jax.vmap(lambda w: R._result(cfg, inst, w).states[..., :2])(w) for w in guesses]  # (R, C, T+1, 2)
    lo, hi = np.asarray(inst.box_lo[0]), np.asarray(inst.box_hi[0])  # with the corner margin
    inside = lambda q: np.any(np.all((q > lo) & (q < hi), -1))
    path = np.asarray(xy[0])
    assert inside(path[0, 0])  # the straight line runs through the box
    assert not inside(path[1, 0]) and not inside(path[2, 0])
    beside = [path[r, 0, np.argmin(np.abs(path[r, 0, :, 0] - 60.0)), 1] for r in (1, 2)]  # y where it passes
    assert beside[0] > hi[1] and beside[1] < lo[1]  # the nearer side first, then the other
    # the box guesses do not depend on the key, the random ones (and vehicle 1's) do
    np.testing.assert_array_equal(guesses[0][1:3, 0], guesses[1][1:3, 0])
    assert not np.array_equal(guesses[0][1:3, 1], guesses[1][1:3, 1])
    assert not np.array_equal(guesses[0][3, 0], guesses[1][3, 0])


def test_a_route_crosses_a_box_exactly_where_points_along_it_lie_inside():
    # the slab test of the box guesses against 4,001 points along each random segment
    rng = np.random.default_rng(0)
    n, boxes = 200, 3
    lo = rng.uniform(-100, 60, (n, boxes, 2))
    hi = lo + rng.uniform(5, 60, (n, boxes, 2))
    active = rng.uniform(size=(n, boxes)) < 0.8
    ends = rng.uniform(-120, 120, (n, 2, 2))
    cfg = R.RelaxConfig(dim=2)

    def crosses(lo, hi, active, ends):
        inst = type("Boxes", (), {"box_lo": lo, "box_hi": hi, "box_active": active})
        return _beside(cfg, inst, ends[0], ends[1])[0]

    got = np.asarray(jax.vmap(crosses)(*(jnp.asarray(a) for a in (lo, hi, active, ends))))
    t = np.linspace(0, 1, 4001)[:, None]
    points = ends[:, None, 0] + t[None] * (ends[:, None, 1] - ends[:, None, 0])  # (n, 4001, 2)
    inside = np.all((points[:, :, None] >= lo[:, None]) & (points[:, :, None] <= hi[:, None]), -1)
    expected = np.any(inside & active[:, None], (1, 2))
    assert 20 < expected.sum() < n - 20  # both kinds occur
    np.testing.assert_array_equal(got, expected)
