"""`planner=relax` (and `planner=choice`) open loop, for ONE scenario: predict the intruders
once, plan the scenario's MILP on the plan grid, fly the plan."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from ..sim.dynamics import Trajectory, discretize, rollout
from ..sim.setup import Setup, plan_horizon
from .convert import lookahead_steps, planned_boxes
from .instance import Instance, Relaxed, RelaxConfig, from_scenario
from .relax import relax


def scenario_config(setup: Setup) -> RelaxConfig:
    """The RelaxConfig of `planner=relax`: the scenario's vehicle on the plan grid, the
    planner's schedule (errors name the planner's field)."""
    cfg, pl = setup.scenario, setup.planner
    try:
        return RelaxConfig(dim=cfg.dim, dt=cfg.dt * pl.step, horizon=plan_horizon(cfg, pl.step), vehicle=cfg.vehicle,
                           iterations=pl.iterations, restarts=pl.restarts, learning_rate=pl.learning_rate,
                           margin=pl.margin, arrival_offsets=tuple(pl.arrival_offsets),
                           moving_steps=lookahead_steps(cfg, pl.step, pl.lookahead),  # = from_scenario's until
                           formation=cfg.formation != "none")
    except ValueError as e:
        raise ValueError(str(e).replace("relax.", "planner.", 1)) from None


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Planned:
    """What `planner=relax` decided for one scenario, on its plan grid (T/step + 1 steps).

    instance: the relaxed problem; plan: the relaxation's plan; intruder_centre,
    intruder_half: (I, T/step + 1, d) m the predicted intruder boxes (before the corner
    margin); known: (I,) bool, the intruders that had reported when the plan was made;
    until: () int, the last plan step the intruder boxes count; replans: () int, how many
    plans were made (1: open loop; the closed loop's `plan` is the flight it committed to,
    see `uavjax.plan.closed_loop`).
    """

    instance: Instance
    plan: Relaxed
    intruder_centre: jax.Array
    intruder_half: jax.Array
    known: jax.Array
    until: jax.Array
    replans: jax.Array


def plan(setup: Setup, scenario, track_, received, key, solve=None) -> tuple[Trajectory, Planned]:
    """`planner=relax` for ONE scenario: at step 0, predict every intruder the tracker has a
    report of (box: `Setup.intruder_half`, the `planner.protect` volume, + 2σ, thesis 3.34),
    plan the scenario's MILP on the plan grid (`solve(cfg, inst, key) -> Relaxed`; default
    the relaxation, `planner=choice` the discrete-choice planner), and fly the plan's forces,
    each held for `step` scenario steps (zero-order hold, so the flight passes exactly
    through the plan's states)."""
    cfg, step = setup.scenario, setup.planner.step
    boxes = planned_boxes(setup, track_, 0)
    known = received[0]
    inst = from_scenario(setup, scenario, boxes, known)
    result = (solve or relax)(scenario_config(setup), inst, key)
    controls = jnp.repeat(result.controls, step, axis=1)
    ad, bd = discretize(cfg.dim, cfg.dt, cfg.vehicle.mass, cfg.vehicle.damping)
    states = jax.vmap(lambda s0, u: rollout(ad, bd, s0, u))(scenario.uav_start, controls)
    until = jnp.asarray(lookahead_steps(cfg, step, setup.planner.lookahead), jnp.int32)
    return Trajectory(states, controls), Planned(inst, result, boxes[0], boxes[1], known, until, jnp.asarray(1, jnp.int32))
