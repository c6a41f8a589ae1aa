"""The verifier against independent references: brute-force enumeration of every discrete
choice with an LP each (scipy's HiGHS, dynamics written out here), hand-built violating
plans, infeasible problems, time limits, warm starts, written models re-read by SCIP."""

import dataclasses
import itertools
import math
from fractions import Fraction

import numpy as np
import pytest
from scipy.optimize import linprog

import verify
from verify.instances import crossing

FAST = verify.Limits(time_limit=60.0, gap=0.0)


def vehicle(start, velocity, goal, **kw):
    base = dict(mass=1.0, v_max=20.0, f_max=10.0, n_faces=8, goal_tolerance=2.0, waypoints=np.zeros((0, 2)))
    base.update(kw)
    return verify.Vehicle(initial_state=np.array([*start, *velocity], float), goal=np.array(goal, float), **base)


def problem(vehicles, horizon, boxes=(), **kw):
    base = dict(dim=2, dt=1.0, horizon=horizon, position_min=np.array([-100.0, -100.0]),
                position_max=np.array([100.0, 100.0]), vehicles=tuple(vehicles),
                static_boxes=tuple(verify.Box(np.array(lo, float), np.array(hi, float)) for lo, hi in boxes),
                fuel_weight=1e-3, vehicle_separation=10.0)
    base.update(kw)
    return verify.Problem(**base)


# ---------------------------------------------------------------- brute force


_BRUTE_FORCE: dict = {}


def brute_force(p: verify.Problem) -> float:
    """The optimum by enumerating arrival steps, box faces and separation faces, one LP each
    (memoised per problem object: test_proof reuses the instances below)."""
    if id(p) not in _BRUTE_FORCE:
        _BRUTE_FORCE[id(p)] = (p, _brute_force(p))
    return _BRUTE_FORCE[id(p)][1]


def _brute_force(p: verify.Problem) -> float:
    """Enumeration of arrival steps, box faces and separation faces, one LP each.

    Variables per vehicle: forces f (T, 2) and |f| slacks w (T, 2). States are affine in f
    through the undamped zero-order hold x' = Ad x + Bd f.
    """
    T, C, dt = p.horizon, len(p.vehicles), p.dt
    nf = 4 * T  # f and w per vehicle
    rows, rhs = [], []

    def affine(c):
        """pos[t] = P0[t] + G[t] @ z, vel[t] = V0[t] + H[t] @ z for the full variable z."""
        v = p.vehicles[c]
        ad = np.block([[np.eye(2), dt * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
        bd = np.vstack([dt**2 / (2 * v.mass) * np.eye(2), dt / v.mass * np.eye(2)])
        x0, gx = v.initial_state.copy(), np.zeros((4, C * nf))
        out = [(x0.copy(), gx.copy())]
        for t in range(T):
            sel = np.zeros((2, C * nf))
            sel[:, c * nf + 2 * t: c * nf + 2 * t + 2] = np.eye(2)
            x0, gx = ad @ x0, ad @ gx + bd @ sel
            out.append((x0.copy(), gx.copy()))
        return out

    states = [affine(c) for c in range(C)]

    def le(coef, b):
        rows.append(coef)
        rhs.append(b)

    base_rows = []
    for c, v in enumerate(p.vehicles):
        normals = np.array([[math.sin(2 * math.pi * h / v.n_faces), math.cos(2 * math.pi * h / v.n_faces)]
                            for h in range(1, v.n_faces + 1)])
        for t in range(T):
            f = np.zeros((2, C * nf))
            f[:, c * nf + 2 * t: c * nf + 2 * t + 2] = np.eye(2)
            w = np.zeros((2, C * nf))
            w[:, c * nf + 2 * T + 2 * t: c * nf + 2 * T + 2 * t + 2] = np.eye(2)
            for a in normals:
                base_rows.append((a @ f, v.f_max))
            for k in range(2):
                base_rows.append((f[k] - w[k], 0.0))
                base_rows.append((-f[k] - w[k], 0.0))
        for t in range(1, T + 1):
            (x0, gx) = states[c][t]
            for a in normals:
                base_rows.append((a @ gx[2:], v.v_max - a @ x0[2:]))
            for k in range(2):
                base_rows.append((gx[k], p.position_max[k] - x0[k]))
                base_rows.append((-gx[k], x0[k] - p.position_min[k]))
    cost = np.zeros(C * nf)
    for c in range(C):
        cost[c * nf + 2 * T: (c + 1) * nf] = p.fuel_weight

    def face_row(c, t, box, face):
        x0, gx = states[c][t]
        k = face // 2
        if face % 2 == 0:  # p_k <= lo_k
            return gx[k], box.lo[k] - p.corner_margin - x0[k]
        return -gx[k], x0[k] - box.hi[k] - p.corner_margin

    def sep_row(i, j, t, face):
        xi, gi = states[i][t]
        xj, gj = states[j][t]
        k = face // 2
        if face % 2 == 0:  # p_i - p_j <= -s
            return gi[k] - gj[k], -p.vehicle_separation - xi[k] + xj[k]
        return gj[k] - gi[k], -p.vehicle_separation + xi[k] - xj[k]

    box_slots = [(c, t, b) for c in range(C) for t in range(1, T + 1) for b in p.static_boxes]
    pair_slots = [(i, j, t) for i in range(C) for j in range(i + 1, C) for t in range(1, T + 1)]
    best = math.inf
    for arrival in itertools.product(range(T + 1), repeat=C):
        hold = []
        for c, a in enumerate(arrival):
            v = p.vehicles[c]
            for t in range(a, T + 1):
                x0, gx = states[c][t]
                for k in range(2):
                    hold.append((gx[k], v.goal[k] + v.goal_tolerance - x0[k]))
                    hold.append((-gx[k], x0[k] - v.goal[k] + v.goal_tolerance))
        if any(not np.any(r) and b < 0 for r, b in hold):
            continue  # the start is outside the goal window at a step that must hold it
        for faces in itertools.product(range(4), repeat=len(box_slots) + len(pair_slots)):
            chosen = [face_row(c, t, b, f) for (c, t, b), f in zip(box_slots, faces)]
            chosen += [sep_row(i, j, t, f) for (i, j, t), f in zip(pair_slots, faces[len(box_slots):])]
            a_ub = np.array([r for r, _ in base_rows + hold + chosen])
            b_ub = np.array([b for _, b in base_rows + hold + chosen])
            res = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=(None, None), method="highs")
            if res.status == 0:
                best = min(best, sum(arrival) + res.fun)
    return best


ONE_BOX = problem([vehicle((0, 0), (10, 0), (45, 0))], 4, boxes=[((10, -6), (32, 6))])
CROSSING_PAIR = problem([vehicle((0, 0), (10, 0), (30, 0)), vehicle((15, -15), (0, 10), (15, 15))], 3)


@pytest.mark.parametrize("p", [ONE_BOX, CROSSING_PAIR], ids=["one_box", "crossing_pair"])
@pytest.mark.parametrize("formulation", [verify.TIGHT, dataclasses.replace(verify.TIGHT, arrival_first=False),
                                         verify.PLAIN], ids=["tight", "tight_faces_first", "plain"])
def test_milp_optimum_equals_brute_force(p, formulation):
    reference = brute_force(p)
    assert math.isfinite(reference)
    for decompose in (True, False):
        sol = verify.solve(verify.build(p, formulation), dataclasses.replace(FAST, decompose=decompose))
        assert sol.status == "optimal"
        assert sol.objective == pytest.approx(reference, abs=1e-6)
        assert sol.bound == pytest.approx(reference, abs=1e-6)
        assert 0 < sol.scip_s <= sol.time_s


def test_the_disjunctions_matter_in_the_brute_force_instances():
    # without the box (or the separation) the optimum is cheaper: the tests above test something
    free = dataclasses.replace(ONE_BOX, static_boxes=())
    apart = dataclasses.replace(CROSSING_PAIR, vehicle_separation=0.0)
    for with_, without in ((ONE_BOX, free), (CROSSING_PAIR, apart)):
        a = verify.solve(verify.build(with_), FAST).objective
        b = verify.solve(verify.build(without), FAST).objective
        assert a > b + 1e-4


# ---------------------------------------------------------------- exact feasibility


def cruise(p: verify.Problem) -> verify.Plan:
    """Zero controls: every vehicle keeps its initial velocity (positions known by hand)."""
    controls = np.zeros((len(p.vehicles), p.horizon, p.dim))
    return verify.Plan(verify.simulate(p, controls).astype(float), controls)


LINE = problem([vehicle((0, 0), (10, 0), (40, 0))], 4)  # p[t] = (10 t, 0); arrives at T = 4


def kinds(p, plan):
    return {(v.kind, v.vehicle, v.step, v.box) for v in verify.check(p, plan).violations}


def test_a_cruising_plan_is_exactly_feasible_with_its_cost():
    f = verify.check(LINE, cruise(LINE))
    assert f.feasible and f.arrival_step == (4,) and f.cost == 4 and f.fuel == 0


def test_box_collision_is_caught_at_its_step():
    p = dataclasses.replace(LINE, static_boxes=(verify.Box(np.array([25.0, -5]), np.array([35.0, 5])),))
    assert kinds(p, cruise(p)) == {("static_box", 0, 3, 0)}


def test_intruder_box_entered_is_caught():
    center = np.full((5, 2), 500.0)
    center[3] = (30.0, 0.0)
    p = dataclasses.replace(LINE, position_max=np.array([600.0, 600.0]),
                            moving_boxes=(verify.MovingBox(center, np.full((5, 2), 4.0)),))
    assert kinds(p, cruise(p)) == {("moving_box", 0, 3, 0)}


def test_popup_counts_from_its_reveal_step_only():
    lo, hi = np.array([5.0, -5]), np.array([15.0, 5])  # the vehicle is inside at step 1 only
    early = dataclasses.replace(LINE, popups=(verify.PopUp(lo, hi, 1),))
    late = dataclasses.replace(LINE, popups=(verify.PopUp(lo, hi, 2),))
    assert kinds(early, cruise(early)) == {("popup", 0, 1, 0)}
    assert verify.check(late, cruise(late)).feasible


def test_a_plan_1e7_inside_a_box_is_caught():
    touching = verify.Box(np.array([25.0, 0.0]), np.array([35.0, 10.0]))  # the path runs along its face
    inside = verify.Box(np.array([25.0, -1e-7]), np.array([35.0, 10.0]))
    assert verify.check(dataclasses.replace(LINE, static_boxes=(touching,)), cruise(LINE)).feasible
    f = verify.check(dataclasses.replace(LINE, static_boxes=(inside,)), cruise(LINE))
    assert {(v.kind, v.step) for v in f.violations} == {("static_box", 3)}
    assert f.violations[0].amount == pytest.approx(1e-7, rel=1e-6)


def test_speed_over_the_hgon_and_force_over_the_hgon():
    plan = cruise(LINE)
    controls = plan.controls.copy()
    controls[0, 0] = (12.0, 0.0)  # f over f_max = 10; v[1] = 22 over v_max = 20
    controls[0, 1] = (-12.0, 0.0)
    bad = verify.Plan(plan.states, controls)
    got = {(v.kind, v.step) for v in verify.check(LINE, bad).violations}
    assert {("force", 0), ("force", 1), ("speed", 1)} <= got
    assert not any(k == "speed" and t != 1 for k, t in got)


def test_missed_waypoint_and_unreached_goal():
    p = dataclasses.replace(LINE, vehicles=(dataclasses.replace(LINE.vehicles[0], waypoints=np.array([[20.0, 8.0]])),))
    assert kinds(p, cruise(p)) == {("waypoint", 0, None, 0)}
    near = dataclasses.replace(p, vehicles=(dataclasses.replace(p.vehicles[0], waypoints=np.array([[20.0, 2.0]])),))
    assert verify.check(near, cruise(near)).feasible
    far = dataclasses.replace(LINE, vehicles=(dataclasses.replace(LINE.vehicles[0], goal=np.array([60.0, 0])),))
    assert kinds(far, cruise(far)) == {("goal", 0, 4, None)}


def test_broken_formation_and_separation():
    a, b = vehicle((0, 0), (10, 0), (40, 0)), vehicle((0, 20), (10, 0), (40, 20))
    offsets = np.array([[0.0, 0.0], [0.0, 20.0]])
    p = problem([a, b], 4, formation=verify.Formation(offsets, "fixed", tolerance=1.0))
    assert verify.check(p, cruise(p)).feasible
    plan = cruise(p)
    controls = plan.controls.copy()
    controls[1, 1] = (0.0, -4.0)  # vehicle 1 drifts towards the leader from step 2
    got = {(v.kind, v.vehicle, v.step) for v in verify.check(p, verify.Plan(plan.states, controls)).violations}
    assert ("formation", 1, 2) in got and ("formation", 1, 1) not in got
    released = dataclasses.replace(p, formation=verify.Formation(offsets, "released", 1.0, (2, 3, 4)))
    assert {v.kind for v in verify.check(released, verify.Plan(plan.states, controls)).violations} == {"goal"}
    close = dataclasses.replace(p, vehicle_separation=25.0, formation=None)
    assert {(v.kind, v.vehicle, v.other) for v in verify.check(close, plan).violations} == {("separation", 0, 1)}


def test_states_are_rederived_from_controls_not_trusted():
    plan = cruise(LINE)
    lying = verify.Plan(plan.states + 1.0, plan.controls)
    f = verify.check(LINE, lying)
    assert f.feasible and f.state_deviation == pytest.approx(1.0)


def test_exact_cost_is_rational():
    plan = cruise(LINE)
    controls = plan.controls.copy()
    controls[0, 0] = (0.1, 0.0)
    f = verify.check(LINE, verify.Plan(plan.states, controls))
    assert isinstance(f.cost, Fraction) and f.fuel == Fraction(0.1)


# ---------------------------------------------------------------- solve, repair, certify


SMALL = problem([vehicle((0, 0), (10, 0), (70, 0))], 8, boxes=[((20, -10), (40, 15))])


def test_solved_plan_certifies_within_the_gap():
    sol = verify.solve(verify.build(SMALL), FAST)
    raw = verify.check(SMALL, sol.plan)
    repaired, why = verify.repair(SMALL, sol.plan)
    assert repaired is not None, why
    cert = verify.certify(SMALL, repaired, verify.Limits(gap=1e-4))
    assert cert.verdict == "certified" and cert.exit_code == 0
    assert cert.gap <= 1e-4 and cert.feasibility.feasible
    assert float(cert.cost) == pytest.approx(sol.objective, abs=1e-3)
    assert raw.arrival_step == cert.feasibility.arrival_step or not raw.feasible
    d = cert.to_dict(SMALL)
    assert d["schema_version"] == verify.SCHEMA_VERSION and d["verdict"] == "certified"
    assert Fraction(d["cost_exact"]) == cert.cost


def test_violating_plan_is_reported_with_a_better_plan():
    cert = verify.certify(SMALL, cruise(SMALL), verify.Limits(gap=1e-4))
    assert cert.verdict == "violated" and cert.exit_code == 1
    assert {v.kind for v in cert.feasibility.violations} >= {"static_box"}
    assert cert.better is not None and verify.check(SMALL, cert.better).feasible


def test_detour_plan_is_proven_suboptimal():
    # a plan around a bigger box also avoids the smaller one, but goes the long way
    big = dataclasses.replace(SMALL, static_boxes=(verify.Box(np.array([20.0, -30]), np.array([40.0, 35])),))
    detour, _ = verify.repair(big, verify.solve(verify.build(big), FAST).plan)
    cert = verify.certify(SMALL, detour, verify.Limits(gap=1e-4))
    assert cert.feasibility.feasible and cert.verdict == "suboptimal" and cert.exit_code == 1
    assert cert.gap > 1e-4 and cert.better_cost < cert.cost
    # stopped after the root node, before proving the optimum: SCIP's cheaper plan proves it
    early = verify.certify(SMALL, detour, verify.Limits(gap=1e-4, node_limit=1))
    assert early.solution.status == "node_limit" and early.verdict == "suboptimal" and "cheaper exists" in early.reason
    assert verify.relative_gap(early.cost, early.better_cost) > 0.25


def test_goal_out_of_reach_is_infeasible_with_a_reason():
    p = dataclasses.replace(SMALL, horizon=2)
    for formulation in (verify.TIGHT, verify.PLAIN):
        sol = verify.solve(verify.build(p, formulation), FAST)
        assert sol.status == "infeasible" and sol.reason
    assert "vehicles[0]" in verify.solve(verify.build(p), FAST).reason
    cert = verify.certify(p, cruise(p))
    assert cert.verdict == "infeasible" and cert.exit_code == 1 and "reach" in cert.reason


def test_limits_that_strike_first_are_undecided_with_both_bounds():
    p = crossing(0)
    sol = verify.solve(verify.build(p), verify.Limits(gap=0.0))
    plan, _ = verify.repair(p, sol.plan)  # within 2e-6 of the optimum: not suboptimal at gap 1e-4
    # coupled, SCIP's root node leaves a gap of ~14 %: stopped there, whatever the machine's speed
    cert = verify.certify(p, plan, verify.Limits(node_limit=1, gap=1e-4, decompose=False))
    assert cert.verdict == "undecided" and cert.exit_code == 2 and cert.solution.status == "node_limit"
    assert cert.gap > 1e-4
    assert cert.bound is not None and cert.bound <= float(cert.cost)
    assert cert.solution.objective is not None


def test_warm_starts_full_partial_and_refused():
    sol = verify.solve(verify.build(SMALL), FAST)
    plan, _ = verify.repair(SMALL, sol.plan)
    for kind in ("full", "controls", "discrete"):
        milp = verify.build(SMALL)
        ws = verify.warm_start(milp, plan, kind)
        assert ws.accepted is (True if kind == "full" else None)
        milp.scip.setParam("limits/gap", 0.0)
        milp.scip.optimize()
        assert milp.scip.getObjVal() == pytest.approx(sol.objective, abs=1e-6)
    free = dataclasses.replace(SMALL, static_boxes=())
    through, _ = verify.repair(free, verify.solve(verify.build(free), FAST).plan)  # flies through the box
    with pytest.raises(verify.ContractError, match="active_face"):
        verify.warm_start(verify.build(SMALL), through)  # its faces count no boxes
    through = dataclasses.replace(through, active_face=None)
    ws = verify.warm_start(verify.build(SMALL), through, "full")
    assert ws.accepted is False and ws.reason.startswith("row static_box(0).vehicle(0)"), ws.reason


def test_written_model_solves_to_the_same_optimum(tmp_path):
    from pyscipopt import Model

    milp = verify.build(SMALL)
    optimum = verify.solve(verify.build(SMALL), verify.Limits(gap=0.0, decompose=False)).objective
    for ext in (".mps", ".lp", ".cip"):
        path = tmp_path / f"model{ext}"
        verify.write_model(milp, path)
        m = Model()
        m.hideOutput()
        m.readProblem(str(path))
        m.optimize()
        assert m.getObjVal() == pytest.approx(optimum, abs=1e-6)


def test_reach_intervals_contain_the_optimal_plan():
    p = crossing(3, n_vehicles=1)
    sol = verify.solve(verify.build(p, verify.PLAIN), verify.Limits(gap=0.0, settings="default"))
    for c in range(len(p.vehicles)):
        pl, ph, vl, vh = verify.reach(p, c)
        x = sol.plan.states[c]
        assert np.all(x[:, :2] >= pl - 1e-6) and np.all(x[:, :2] <= ph + 1e-6)
        assert np.all(x[:, 2:] >= vl - 1e-6) and np.all(x[:, 2:] <= vh + 1e-6)


def test_limits_are_validated():
    with pytest.raises(ValueError, match="Limits.gap"):
        verify.Limits(gap=2)
    with pytest.raises(ValueError, match="Limits.time_limit"):
        verify.Limits(time_limit=0)


# ---------------------------------------------------------------- the rest of the model


def solved(p, formulation=verify.TIGHT):
    sol = verify.solve(verify.build(p, formulation), FAST)
    assert sol.status == "optimal", sol.reason
    plan, why = verify.repair(p, sol.plan)
    assert plan is not None, why
    exact = verify.check(p, plan)
    assert exact.feasible, exact.violations[:3]
    return sol, exact


def test_waypoint_popup_and_min_speed_in_the_milp():
    base_sol, _ = solved(SMALL)
    v = dataclasses.replace(SMALL.vehicles[0], waypoints=np.array([[50.0, -25.0]]), v_min=3.0)
    p = dataclasses.replace(SMALL, vehicles=(v,),
                            popups=(verify.PopUp(np.array([45.0, -5.0]), np.array([55.0, 5.0]), 3),))
    sol, _ = solved(p)
    assert sol.objective > base_sol.objective
    plain, _ = solved(p, verify.PLAIN)
    assert plain.objective == pytest.approx(sol.objective, abs=1e-6)


def test_min_speed_violation_before_arrival_only():
    v = dataclasses.replace(LINE.vehicles[0], v_min=5.0)
    p = dataclasses.replace(LINE, vehicles=(v,))
    plan = cruise(p)
    controls = plan.controls.copy()
    controls[0, 0] = (-8.0, 0.0)  # v[1] = 2 m/s, below v_min, long before arrival
    got = {(x.kind, x.step) for x in verify.check(p, verify.Plan(plan.states, controls)).violations}
    assert ("min_speed", 1) in got
    # cruise 3 steps, brake to 0 at the goal (35, 0) by step 4, then hover at 0 m/s
    stop = dataclasses.replace(p, horizon=6, vehicles=(dataclasses.replace(v, goal=np.array([35.0, 0])),))
    controls = np.zeros((1, 6, 2))
    controls[0, 3] = (-10.0, 0.0)
    exact = verify.check(stop, verify.Plan(verify.simulate(stop, controls).astype(float), controls))
    assert exact.arrival_step == (4,) and exact.feasible


def test_fixed_formation_in_the_milp():
    a, b = vehicle((0, 0), (10, 0), (60, 0)), vehicle((0, 20), (10, 0), (60, 20))
    box = ((20, 30), (40, 50))  # in the follower's way only
    p = problem([a, b], 7, boxes=[box], formation=verify.Formation(np.array([[0.0, 0], [0, 20]]), "fixed", 0.5))
    sol, _ = solved(p)
    free, _ = solved(dataclasses.replace(p, formation=None))
    assert sol.objective >= free.objective - 1e-9
    assert verify.solve(verify.build(p, verify.PLAIN), FAST).objective == pytest.approx(sol.objective, abs=1e-6)


def test_three_dimensional_problem_agrees_across_formulations():
    def v3(start, velocity, goal):
        return verify.Vehicle(initial_state=np.array([*start, *velocity], float), goal=np.array(goal, float),
                              mass=1.0, v_max=20.0, f_max=10.0, n_faces=8, goal_tolerance=2.0, vz_min=-3, vz_max=3,
                              fz_min=-5, fz_max=5, waypoints=np.zeros((0, 3)))

    p = verify.Problem(dim=3, dt=1.0, horizon=6, position_min=np.array([-100.0, -100, 0]),
                       position_max=np.array([100.0, 100, 50]), vehicles=(v3((0, 0, 10), (10, 0, 0), (60, 0, 10)),),
                       static_boxes=(verify.Box(np.array([20.0, -8, 0]), np.array([35.0, 8, 14])),), fuel_weight=1e-3)
    sol, _ = solved(p)
    plain = verify.solve(verify.build(p, verify.PLAIN), FAST)
    assert plain.objective == pytest.approx(sol.objective, abs=1e-6)
    under = dataclasses.replace(p, static_boxes=(verify.Box(np.array([20.0, -8, 0]), np.array([35.0, 8, 100])),))
    assert verify.solve(verify.build(under), FAST).objective > sol.objective - 1e-9


def test_python_built_bad_input_names_the_field():
    bad = dataclasses.replace(SMALL, vehicles=(dataclasses.replace(SMALL.vehicles[0], v_max=-1.0),))
    with pytest.raises(verify.ContractError, match=r"vehicles\[0\]\.v_max: must be > 0"):
        verify.build(bad)
    short = verify.Plan(np.zeros((1, 3, 4)), np.zeros((1, 2, 2)))
    with pytest.raises(verify.ContractError, match="states: must have shape"):
        verify.check(SMALL, short)
    with pytest.raises(verify.ContractError, match="states: must be finite"):
        verify.check(SMALL, verify.Plan(np.full((1, 9, 4), np.nan), np.zeros((1, 8, 2))))


def test_concurrent_threads_reach_the_same_optimum():
    one = verify.solve(verify.build(SMALL), FAST)
    two = verify.solve(verify.build(SMALL), dataclasses.replace(FAST, threads=2))
    assert two.status == "optimal" and two.objective == pytest.approx(one.objective, abs=1e-6)


def test_moving_box_counts_until_its_last_step():
    center = np.full((5, 2), 500.0)
    center[3:] = (40.0, 0.0)  # parked on the goal from step 3 on
    half = np.full((5, 2), 4.0)
    wide = dataclasses.replace(LINE, position_max=np.array([600.0, 600.0]))
    blocked = dataclasses.replace(wide, moving_boxes=(verify.MovingBox(center, half),))
    ends = dataclasses.replace(wide, moving_boxes=(verify.MovingBox(center, half, until=2),))
    assert kinds(blocked, cruise(blocked)) == {("moving_box", 0, 4, 0)}
    assert verify.check(ends, cruise(ends)).feasible
    assert verify.solve(verify.build(blocked), FAST).status == "infeasible"
    assert solved(ends)[0].objective == pytest.approx(solved(wide)[0].objective, abs=1e-9)
    again = verify.problem_from_dict(verify.problem_to_dict(ends))
    assert again.moving_boxes[0].until == 2 and verify.problem_from_dict(verify.problem_to_dict(blocked)).moving_boxes[0].until is None
    bad = verify.problem_to_dict(ends)
    bad["moving_boxes"][0]["until"] = 5
    with pytest.raises(verify.ContractError, match=r"moving_boxes\[0\]\.until: must be <= horizon = 4"):
        verify.problem_from_dict(bad)


def test_repair_keeps_a_hover_after_arrival_under_min_speed():
    # the optimum hovers at its goal after arriving; v_min holds before arrival only, so
    # the repair must not hold the plan's minimum-speed faces after it
    v = dataclasses.replace(LINE.vehicles[0], v_min=5.0, goal=np.array([35.0, 0]))
    p = dataclasses.replace(LINE, horizon=6, vehicles=(v,))
    sol, exact = solved(p)
    assert exact.arrival_step[0] < p.horizon - 1 and float(exact.cost) == pytest.approx(sol.objective, abs=1e-4)
    for free in (False, True):
        plan, why = verify.repair(p, sol.plan, free_arrival=free)
        assert plan is not None and verify.check(p, plan).feasible, why


def test_relative_gap_and_arrival_step_by_hand():
    assert verify.relative_gap(40.0, 39.0) == pytest.approx(1 / 40)
    assert verify.relative_gap(40.0, 41.0) == 0.0  # a bound above the cost proves nothing more
    assert verify.relative_gap(0.5, 0.25) == pytest.approx(0.25)  # below one step: absolute
    assert verify.relative_gap(40.0, None) is None
    assert verify.relative_gap(Fraction(3), Fraction(2)) == pytest.approx(1 / 3)  # proofs' exact bounds
    from verify.constraints import arrival_step

    assert arrival_step([False, True, False, True, True]) == 3  # the last entry that stays
    assert arrival_step([True, True, True]) == 0
    assert arrival_step([True, True, False]) == -1
