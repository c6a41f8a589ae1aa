"""Scenario batches become valid verify.Problem / Plan instances."""

import jax
import numpy as np

import verify
from uavjax.plan.convert import intruder_boxes, to_plan, to_problem


def test_a_batch_scenario_converts_to_a_valid_problem_and_plan(relax_run):
    setup, out = relax_run
    for i in range(4):
        one = jax.tree_util.tree_map(lambda a: a[i], out)
        boxes = intruder_boxes(setup.axis_model(), one.track, step=5, n_steps=setup.scenario.horizon,
                               half_size=setup.safety.intruder_half(setup.scenario.dim))
        problem = to_problem(setup, one.scenario, boxes)
        again = verify.problem_from_dict(verify.problem_to_dict(problem))  # validates every field
        assert len(again.vehicles) == 3 and len(again.static_boxes) == int(one.scenario.box_active.sum())
        assert len(again.moving_boxes) == int(one.scenario.intruder_active.sum())
        active = np.flatnonzero(one.scenario.intruder_active)
        if active.size:
            j = active[0]
            np.testing.assert_allclose(again.moving_boxes[0].center[0], one.track.position[5, j])
            sigma = np.sqrt(one.track.cov[5, j, :, 0, 0])
            # the NMAC's box: 500 ft across, 100 ft up and down, each + 2σ of its axis
            box = np.array([setup.safety.intruder_box] * 2 + [setup.safety.intruder_box_vertical])
            np.testing.assert_allclose(again.moving_boxes[0].half_size[0], box + 2 * sigma)
            assert np.all(np.diff(again.moving_boxes[0].half_size[:, 0]) > 0)  # σ grows with look-ahead
        np.testing.assert_allclose(np.linalg.norm(again.formation.offsets[:, :2], axis=1), [0, 40 * 2**0.5, 40 * 2**0.5])
        plan = to_plan(one.scenario, one.flight)
        verify.check_plan(plan, again)
        # a plan's total fuel term stays below one step of arrival time
        assert again.fuel_weight * np.abs(plan.controls).sum(axis=(1, 2)).max() < 1.0
