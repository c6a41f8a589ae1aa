"""The Problem/Plan contract: JSON round trips and validation that names the field."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import verify
from verify import ContractError, problem_from_dict, problem_to_dict


def base_problem(dim=3):
    z = [50.0] if dim == 3 else []
    return {
        "schema_version": 1,
        "dim": dim,
        "dt": 1.0,
        "horizon": 10,
        "position_min": [-500.0, -500.0] + ([0.0] if dim == 3 else []),
        "position_max": [500.0, 500.0] + ([200.0] if dim == 3 else []),
        "vehicles": [
            {"initial_state": [-400.0, 0.0] + z + [20.0, 0.0] + ([0.0] if dim == 3 else []),
             "goal": [400.0, 0.0] + z, "mass": 2.0, "v_max": 35.0, "f_max": 20.0},
            {"initial_state": [-400.0, 50.0] + z + [20.0, 0.0] + ([0.0] if dim == 3 else []),
             "goal": [400.0, 50.0] + z, "mass": 2.0, "v_max": 35.0, "f_max": 20.0},
        ],
        "static_boxes": [{"lo": [-50.0, -50.0] + ([0.0] if dim == 3 else []),
                          "hi": [50.0, 50.0] + ([200.0] if dim == 3 else [])}],
        "popups": [{"lo": [100.0, 100.0] + ([0.0] if dim == 3 else []),
                    "hi": [150.0, 150.0] + ([100.0] if dim == 3 else []), "reveal_step": 4}],
    }


def test_valid_problem_loads_with_defaults():
    p = problem_from_dict(base_problem())
    assert p.dim == 3 and len(p.vehicles) == 2 and p.n_boxes == 2
    assert p.vehicles[0].n_faces == 16 and p.vehicles[0].waypoints.shape == (0, 3)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d["vehicles"][1].update(v_max=-3), "vehicles[1].v_max: must be > 0, got -3"),
        (lambda d: d["vehicles"][0].pop("mass"), "vehicles[0].mass: is required"),
        (lambda d: d.update(schema_version=7), "schema_version: must be 1, got 7"),
        (lambda d: d.update(dim=4), "dim: must be 2 or 3, got 4"),
        (lambda d: d["vehicles"][0].update(goal=[1.0, 2.0]), "vehicles[0].goal: must have shape (3), got (2,)"),
        (lambda d: d["vehicles"][0].update(goal=[1.0, float("nan"), 3.0]), "vehicles[0].goal: must be finite"),
        (lambda d: d["vehicles"][0].update(mass="heavy"), "vehicles[0].mass: must be a number"),
        (lambda d: d["vehicles"][0].update(initial_state=[0.0, 0, 50, 20, 0, 0]),
         "vehicles[0].initial_state: starts inside static_boxes[0]"),
        (lambda d: d["static_boxes"][0].update(lo=[60.0, -50.0, 0.0]), "static_boxes[0].lo: must be < hi on axis 0"),
        (lambda d: d["popups"][0].update(reveal_step=-1), "popups[0].reveal_step: must be >= 0, got -1"),
        (lambda d: d["vehicles"][0].update(v_min=40.0), "vehicles[0].v_min: must be <= v_max (35), got 40"),
        (lambda d: d["vehicles"][0].update(initial_state=[-400.0, 0, 50, 40, 0, 0]),
         "vehicles[0].initial_state: horizontal speed 40 m/s exceeds v_max 35"),
        (lambda d: d["vehicles"][1].update(goal=[900.0, 0.0, 50.0]),
         "vehicles[1].goal: lies outside position_min..position_max"),
        (lambda d: d.update(vehicles=[]), "vehicles: must be a non-empty list"),
        (lambda d: d.update(formation={"offsets": [[0.0, 0, 0], [0.0, 40, 0]], "mode": "loose"}),
         "formation.mode: must be one of"),
        (lambda d: d.update(moving_boxes=[{"center": [[0.0, 0, 0]] * 11, "half_size": [[1.0, 1, 1]] * 10}]),
         "moving_boxes[0].half_size: must have shape (11, 3), got (10, 3)"),
    ],
)
def test_each_validation_error_names_its_field(edit, message):
    d = base_problem()
    edit(d)
    with pytest.raises(ContractError) as info:
        problem_from_dict(d)
    assert str(info.value).startswith(message), str(info.value)


def test_bad_json_file_is_a_contract_error(tmp_path):
    path = tmp_path / "p.json"
    path.write_text("{not json")
    with pytest.raises(ContractError, match="is not valid JSON"):
        verify.load_problem(path)
    with pytest.raises(ContractError, match="cannot be read"):
        verify.load_problem(tmp_path / "missing.json")


finite = st.floats(-400, 400, allow_nan=False, width=64)


@settings(max_examples=40, deadline=None)
@given(
    dim=st.sampled_from([2, 3]),
    offsets=st.lists(finite, min_size=2, max_size=2),
    horizon=st.integers(1, 6),
    eps=st.floats(0, 1, allow_nan=False),
    data=st.data(),
)
def test_problem_and_plan_round_trip_exactly(tmp_path_factory, dim, offsets, horizon, eps, data):
    d = base_problem(dim)
    d["horizon"] = horizon
    d["fuel_weight"] = eps
    d["vehicles"][0]["goal"][:2] = [offsets[0] / 2, 400.0]
    d["moving_boxes"] = [{
        "center": data.draw(st.lists(st.lists(finite, min_size=dim, max_size=dim), min_size=horizon + 1,
                                     max_size=horizon + 1)),
        "half_size": [[10.0] * dim] * (horizon + 1),
    }]
    d["formation"] = {"offsets": [[0.0] * dim, [0.0, 50.0] + [0.0] * (dim - 2)], "mode": "released"}
    p = problem_from_dict(d)
    text = json.dumps(problem_to_dict(p))
    q = problem_from_dict(json.loads(text))
    assert problem_to_dict(q) == problem_to_dict(p)
    np.testing.assert_array_equal(q.moving_boxes[0].center, p.moving_boxes[0].center)

    rng = np.random.default_rng(abs(hash(text)) % 2**32)
    plan = verify.Plan(
        states=rng.normal(size=(2, horizon + 1, 2 * dim)) * 100,
        controls=rng.normal(size=(2, horizon, dim)),
        arrival_step=np.array([horizon, 0]),
        active_face=rng.integers(0, 2 * dim, size=(2, p.n_boxes, horizon + 1)),
    )
    path = tmp_path_factory.mktemp("plan") / "plan.json"
    verify.save_plan(path, plan)
    back = verify.load_plan(path, p)
    np.testing.assert_array_equal(back.states, plan.states)  # bit-exact through JSON
    np.testing.assert_array_equal(back.controls, plan.controls)
    np.testing.assert_array_equal(back.active_face, plan.active_face)


def test_plan_shapes_are_checked_against_the_problem():
    p = problem_from_dict(base_problem())
    plan = {"schema_version": 1, "states": np.zeros((2, 5, 6)).tolist(), "controls": np.zeros((2, 4, 3)).tolist()}
    with pytest.raises(ContractError, match=r"states: must have shape \(2, 11, 6\)"):
        verify.plan_from_dict(plan, p)
    plan["controls"] = np.zeros((2, 3, 3)).tolist()
    with pytest.raises(ContractError, match="controls: must have shape"):
        verify.plan_from_dict(plan)


def test_a_missing_plan_is_a_contract_error_not_a_traceback():
    from verify.instances import crossing

    with pytest.raises(ContractError, match="plan: must be a verify.Plan, got NoneType"):
        verify.repair(crossing(0), None)
