"""The closed loop of planner=choice (the default), relax and the oracles against
hand-built encounters, the open-loop plan, and itself in other batch and chunk sizes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import verify
from uavjax.plan.closed_loop import true_boxes
from uavjax.plan.convert import swept, to_problem
from uavjax.plan.pipeline import eval_chunk, fly_scenario
from uavjax.plan.instance import take, to_plan
from uavjax.sim.scenario import Scenario, ScenarioConfig
from uavjax.sim.setup import PlannerConfig, Setup, oracle_of

HEAD_ON = ScenarioConfig(dim=2, horizon=100, airspace=(2500.0, 2500.0), n_uavs=(1, 1), n_intruders=(1, 1),
                         n_boxes=(0, 2), n_popups=(0, 1))
KEY = jax.random.key(0)
NO_BOXES = dict(box_lo=np.zeros((2, 2)), box_hi=np.ones((2, 2)), box_active=np.array([False, False]))
# a corridor 160 m wide along y = 0 from x = -300 to 300: walls to the airspace's edges
CORRIDOR = dict(box_lo=np.array([[-300.0, 80.0], [-300.0, -1250.0]]), box_hi=np.array([[300.0, 1250.0], [300.0, -80.0]]),
                box_active=np.array([True, True]))


def encounter(intruder: np.ndarray, intruder_active: bool = True, boxes=NO_BOXES) -> Scenario:
    """One UAV flying east along y = 0 from x = -1000 m at 25 m/s to x = 1000 m, and one
    intruder on the path intruder (T+1, 4) (x, y, vx, vy)."""
    nothing = np.zeros((1, 2))
    return Scenario(
        uav_start=np.array([[-1000.0, 0.0, 25.0, 0.0]]), uav_goal=np.array([[1000.0, 0.0]]),
        uav_cruise=np.array([25.0]), uav_active=np.array([True]),
        intruder=intruder[:, None], intruder_active=np.array([intruder_active]), **boxes,
        popup_lo=nothing, popup_hi=nothing + 1, popup_reveal=np.array([0]), popup_active=np.array([False]),
        index=np.array(0))


def head_on(intruder_active: bool) -> Scenario:
    """An intruder flying west at 60 m/s along the UAV's line, 4.2 km away at step 0: they
    meet after ~45 s, beyond the 30-s look-ahead of a plan made at step 0."""
    t = np.arange(HEAD_ON.horizon + 1.0)
    return encounter(np.stack([3200.0 - 60.0 * t, 0 * t, -60.0 + 0 * t, 0 * t], -1), intruder_active)


def crossing(at: float) -> Scenario:
    """The UAV's route runs through a corridor (`CORRIDOR`) that an intruder flying north
    at 40 m/s along x = 0 crosses at `at` s; its box (the NMAC cylinder, 2σ, the sweep of a
    plan step) fills the corridor for ~9 s either side. At 30 s no plan can be through
    before it (1,180 m in 21 s at 35 m/s), so the only safe plan waits behind it; at 45 s
    the UAV at full speed is through 8 s before it comes, and waiting is later."""
    t = np.arange(HEAD_ON.horizon + 1.0)
    return encounter(np.stack([0 * t, 40.0 * (t - at), 0 * t, 40.0 + 0 * t], -1), boxes=CORRIDOR)


def across_the_goal_after_the_end(at: float = 115.0) -> Scenario:
    """An intruder flying north at 40 m/s through the UAV's goal at `at` s, after the
    mission's end (100 s): its predicted boxes cross the goal only in the plan window's
    steps past the end, which are never flown."""
    t = np.arange(HEAD_ON.horizon + 1.0)
    return encounter(np.stack([1000.0 + 0 * t, 40.0 * (t - at), 0 * t, 40.0 + 0 * t], -1))


@pytest.fixture(scope="module")
def encounters():
    """planner -> (setup, Outcome of [head-on, the same without its intruder, the crossing
    where the UAV must wait, the one where it must pass ahead, an intruder across the goal
    after the mission's end]), in float32 as the eval
    runs (in float64 the first plan of the crossing at 30 s runs into the corridor's wall:
    docs/models.md, "The closed loop"); "reordered": the closed loop's run of the same
    scenarios in another order (the same compiled function) and that order."""
    cases = [head_on(True), head_on(False), crossing(30.0), crossing(45.0), across_the_goal_after_the_end()]
    choice = PlannerConfig(name="choice", replan=5.0)
    out = {}
    for name, planner in {"open": PlannerConfig(name="choice"), "closed": choice, "oracle": oracle_of(choice, 1.0),
                          "relax": PlannerConfig(name="relax", replan=5.0, restarts=1, first_restarts=1,
                                                 iterations=300)}.items():
        setup = Setup(scenario=HEAD_ON, planner=planner)
        with jax.enable_x64(False):
            batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *cases)
            run = jax.jit(jax.vmap(lambda s, i: fly_scenario(setup, s, KEY, i)))
            out[name] = setup, jax.device_get(run(batch, jnp.arange(len(cases))))
            if name == "closed":
                order = np.array([2, 0, 4, 3, 1])
                reordered = jax.tree_util.tree_map(lambda a: a[order], batch)
                out["reordered"] = order, jax.device_get(run(reordered, jnp.asarray(order)))
    return out


def test_the_closed_loop_avoids_a_head_on_intruder_the_open_loop_plan_cannot_see(encounters):
    nmac = {name: int(encounters[name][1].metrics.nmac[0]) for name in ("open", "closed", "oracle", "relax")}
    assert nmac["open"] >= 1 and nmac["closed"] == 0 and nmac["relax"] == 0, nmac
    assert nmac["oracle"] <= nmac["closed"]
    for name in ("closed", "oracle", "relax"):
        out = encounters[name][1]
        assert out.metrics.min_horizontal[0, 0, 0] >= 500 * 0.3048
        assert out.metrics.reached_goal_step[0, 0] >= 0  # and it still arrives
        assert int(out.planned.replans[0]) == 20  # every plan step of the 100-s mission


def test_without_intruders_the_closed_loop_starts_as_the_open_loop_plan_and_only_improves_it(encounters):
    open_, closed = encounters["open"][1], encounters["closed"][1]
    # the same first plan but for the open loop's last joint solve, which the closed loop's
    # first plan skips where its vehicles' plans already hold (`choice.plan(polish=False)`):
    # its first plan step is flown either way, within 0.05 N
    np.testing.assert_allclose(closed.flight.controls[1, :, :5], open_.flight.controls[1, :, :5], atol=0.05)
    assert float(closed.planned.plan.violation[1]) <= float(open_.planned.plan.violation[1]) + 1e-6
    assert int(closed.metrics.reached_goal_step[1, 0]) >= 0
    late = lambda a: a if a >= 0 else 10**6
    assert late(int(closed.planned.plan.arrival_step[1, 0])) <= late(int(open_.planned.plan.arrival_step[1, 0]))


def test_the_closed_loop_waits_behind_a_crossing_intruder_or_passes_ahead_of_it(encounters):
    out = encounters["closed"][1]
    x = out.flight.states[:, 0, :, 0]  # (cases, T+1) m east
    crossed = lambda case: int(np.argmax(x[case] >= 0.0))  # the step the UAV is at the intruder's line
    assert crossed(2) > 30 and crossed(3) < 45, (crossed(2), crossed(3))
    for case in (2, 3):
        assert int(out.metrics.nmac[case]) == 0
        assert float(np.min(out.metrics.box_distance[case])) >= 0.0  # never into the corridor's walls
        assert int(out.metrics.reached_goal_step[case, 0]) >= 0


def test_an_intruder_predicted_across_the_goal_after_the_end_does_not_move_a_uav_that_arrived(encounters):
    out = encounters["closed"][1]
    arrival = int(out.metrics.reached_goal_step[4, 0])
    off = np.linalg.norm(out.flight.states[4, 0, arrival:, :2] - np.array([1000.0, 0.0]), axis=-1)
    assert arrival >= 0 and np.max(off) <= HEAD_ON.vehicle.goal_tolerance, (arrival, np.max(off))


def test_the_committed_plan_is_the_flight_and_certifies_as_a_plan(encounters):
    setup, out = encounters["closed"]
    one = take(out.planned, 0)
    np.testing.assert_allclose(out.flight.controls[0, :, ::5], one.plan.controls, rtol=1e-6)
    np.testing.assert_allclose(out.flight.states[0, :, ::5], one.plan.states, atol=1e-2)
    scenario = take(out.scenario, 0)
    problem = to_problem(setup, scenario, (one.intruder_centre, one.intruder_half), 5, one.known, int(one.until))
    assert len(problem.moving_boxes) == 1 and problem.moving_boxes[0].until == 20
    exact = verify.check(problem, to_plan(one.plan, one.instance, problem))
    # the JAX violation of the committed plan is the exact check's, to float32 rounding
    worst = max((v.amount for v in exact.violations), default=0.0)
    np.testing.assert_allclose(float(one.plan.violation), worst, atol=0.05)


def test_true_boxes_sweep_the_intruder_between_plan_steps():
    setup = Setup(scenario=HEAD_ON, planner=PlannerConfig(name="oracle", replan=5.0))
    scenario = jax.tree_util.tree_map(jnp.asarray, head_on(True))
    centre, half = true_boxes(setup, scenario, 10, 20)  # scenario steps 10..30, plan steps of 5
    assert centre.shape == (1, 5, 2)
    # inner plan step k covers the intruder at scenario steps 10 + 5k - 2 .. 10 + 5k + 2
    x = 3200.0 - 60.0 * (10 + 5 * np.arange(1, 4))
    np.testing.assert_allclose(centre[0, 1:4, 0], x, atol=1e-3)
    box = setup.safety.intruder_box  # 500 ft
    np.testing.assert_allclose(half[0, 1:4, 0], box + 120.0, atol=1e-3)
    np.testing.assert_allclose(half[0, :, 1], box, atol=1e-3)
    # the hull of boxes [c - 1, c + 1] at c = 0..6, every 3 steps: 0..1, 2..4, 5..6
    c, h = swept(jnp.arange(7.0)[None, :, None], jnp.ones((1, 7, 1)), 3)
    np.testing.assert_allclose(np.asarray(c)[0, :, 0], [0.5, 3.0, 5.5])
    np.testing.assert_allclose(np.asarray(h)[0, :, 0], [1.5, 2.0, 1.5])


def test_closed_loop_is_reproducible_whatever_its_place_in_the_batch(encounters):
    """A scenario's flight does not depend on its neighbours, though a batch's re-plans share
    one list of the LPs they need (`compaction.map_where`)."""
    order, reordered = encounters["reordered"]
    whole = encounters["closed"][1]
    for a, b in zip(jax.tree_util.tree_leaves(whole), jax.tree_util.tree_leaves(reordered)):
        np.testing.assert_allclose(np.asarray(a)[order], np.asarray(b), rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("planner, n", [(PlannerConfig(name="choice", replan=5.0), 3),
                                        (PlannerConfig(name="straight"), 1)], ids=["closed", "straight"])
def test_a_scenario_is_sampled_and_flown_the_same_bit_for_bit_in_any_chunk(planner, n):
    """The eval's closed loop and `straight` in float32: a scenario, its plans and its flight
    are the same to the last bit whatever its chunk (`pipeline.each` runs every group of
    scenarios at one width; a vmap of another width rounds differently, and a re-plan's
    choices amplify it). `straight` flies it alone and third in a chunk of 3: XLA simplifies
    a group of copies of one scenario unless `each`'s barriers stop it. The closed loop, whose
    compile costs ~25 s, flies it first and third in two chunks of 3 (one program), beside
    other neighbours: its re-plans share one list of the LPs they need (`compaction`)."""
    cfg = ScenarioConfig(dim=2, horizon=40, airspace=(1200.0, 1200.0), n_uavs=(2, 2), n_intruders=(1, 2),
                         n_boxes=(0, 1), n_popups=(0, 0), miss_distance=50.0)
    setup = Setup(scenario=cfg, planner=planner)
    with jax.enable_x64(False):
        chunk = jax.device_get(eval_chunk(setup, KEY, 2, 3, n_keep=3))
        elsewhere = jax.device_get(eval_chunk(setup, KEY, 4, n, n_keep=n))
    assert int(elsewhere[3][0].index[0]) == 4 and int(np.sum(elsewhere[3][0].intruder_active)) >= 1
    # metrics, sizes, plan summaries, then the kept scenario, flight and plans
    for a, b in zip(jax.tree_util.tree_leaves(chunk), jax.tree_util.tree_leaves(elsewhere)):
        np.testing.assert_array_equal(np.asarray(a)[2], np.asarray(b)[0])


def test_bad_replan_settings_name_the_field():
    with pytest.raises(ValueError, match="planner.replan: must be a multiple of the plan step 5 s"):
        Setup(planner=PlannerConfig(name="relax", replan=7.0))
    with pytest.raises(ValueError, match="planner.replan: must be at most planner.lookahead"):
        Setup(planner=PlannerConfig(name="relax", replan=35.0))
    with pytest.raises(ValueError, match="planner.replan: planner=oracle is a closed loop"):
        PlannerConfig(name="oracle")
    with pytest.raises(ValueError, match="planner.replan_learning_rate: must be > 0"):
        PlannerConfig(replan_learning_rate=0.0)
    with pytest.raises(ValueError, match="planner.near_term: must be >= 0 s"):
        PlannerConfig(near_term=-1.0)
    with pytest.raises(ValueError, match="planner.prediction_tolerance: must be >= 0 m"):
        PlannerConfig(prediction_tolerance=-1.0)
    with pytest.raises(ValueError, match="planner.prediction_growth: must be >= 0 s"):
        PlannerConfig(prediction_growth=-1.0)


def test_avoidable_flies_the_oracle_on_the_same_encounters():
    """`planner.avoidable`: the chunk's oracle NMACs are those of the oracle run on its own
    (same scenarios, reports and streams), and an NMAC is avoidable where the oracle had none."""
    from uavjax.app.eval_job import scenario_rows, summarise
    from uavjax.sim.setup import oracle_of

    cfg = ScenarioConfig(dim=2, horizon=40, airspace=(1200.0, 1200.0), n_uavs=(2, 2), n_intruders=(2, 2),
                         n_boxes=(0, 0), n_popups=(0, 0), miss_distance=50.0)
    straight = PlannerConfig(name="straight", avoidable=True, iterations=30, restarts=1, arrival_offsets=(0,),
                             replan_iterations=10, replan_restarts=2)
    setup = Setup(scenario=cfg, planner=straight)
    metrics, sizes, summary, _ = jax.device_get(eval_chunk(setup, KEY, 0, 6))
    oracle = Setup(scenario=cfg, planner=oracle_of(straight, cfg.dt))
    assert oracle.planner.name == "oracle" and oracle.planner.replan == 5.0 and not oracle.planner.avoidable
    alone = jax.device_get(eval_chunk(oracle, KEY, 0, 6))[0]
    np.testing.assert_array_equal(summary["oracle_nmac"], alone.nmac)
    assert np.sum(metrics.nmac > 0) > np.sum(alone.nmac > 0)  # close encounters: the oracle avoids some
    r = {**{f"m_{k}": v for k, v in vars(metrics).items()}, **{f"n_{k}": v for k, v in sizes.items()},
         **{f"p_{k}": v for k, v in summary.items()}}
    rows = scenario_rows(r)
    assert [row["nmac_avoidable"] for row in rows] == [int(a > 0 and b == 0) for a, b in zip(metrics.nmac, alone.nmac)]
    s = summarise(r, setup, 6, 0)
    assert s["scenarios_with_avoidable_nmac"] == sum(row["nmac_avoidable"] for row in rows)
    assert s["scenarios_with_oracle_nmac"] == int(np.sum(alone.nmac > 0))
    with pytest.raises(ValueError, match="planner.avoidable: the oracle is what avoidable is measured against"):
        PlannerConfig(name="oracle", replan=5.0, avoidable=True)
