"""The closed loop of `planner=choice` (the eval's default), `planner=relax` and their
oracles (thesis §3.2: re-plan as the intruders are sensed), for ONE scenario inside the
batched pipeline.

Every `planner.replan` seconds the planner re-plans the whole remaining mission from the
UAVs' CURRENT states, against the static boxes, the pop-ups revealed so far and the
intruders' CURRENT predicted boxes over the look-ahead (never past the scenario's end),
starting from the previous plan shifted by the elapsed plan steps (`Loop`:
`choice.replan`, or the relaxation warm-started); the first `replan` seconds of each plan
are flown.
The plan window always spans the plan horizon T (static shapes): at re-plan k its step j
is the mission's plan step k + j, and steps past the scenario's end only hold the goal.

`planner=oracle` (relax) and `planner.truth` (choice) are the same loop with the TRUE
intruder paths as its boxes (perfect surveillance: every intruder known from step 0, no
2σ): the floor against which the tracked loop's NMACs are the tracker's fault, not the
planner's.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from ..sim.dynamics import Trajectory, discretize, rollout
from ..sim.setup import Setup, plan_horizon, replan_steps
from . import choice
from .convert import corner_margin, lookahead_steps, planned_boxes, swept
from .instance import Instance, from_scenario
from .open_loop import Planned, scenario_config
from .relax import refine
from .starts import earliest_arrival, initial, steered, unforce
from .violations import plan_of

ABSENT = 1.0e4  # m beyond the airspace: where a box that did not count at a step is put


def first_config(setup: Setup):
    """The relaxation of the first plan: `planner=relax`'s with `first_restarts`, safety
    first (a plan that is late can be mended by the next re-plan, one inside a box may be an
    NMAC), the near term first (`planner.near_term` on the plan grid)."""
    relax, pl = scenario_config(setup), setup.planner
    return dataclasses.replace(relax, safety_first=True, restarts=pl.first_restarts, near_term=pl.near_term / relax.dt,
                               prediction_tolerance=pl.prediction_tolerance)


def warm_config(setup: Setup):
    """The relaxation of a re-plan: one start (the previous plan, shifted), the planner's
    `replan_iterations` and `replan_learning_rate`, and the last decade of the first plan's
    continuation (the warm start is already near its optimum: a low penalty and a wide
    smooth max would first pull it back through the boxes)."""
    first, pl = first_config(setup), setup.planner
    mu, tau = first.penalty[1], first.temperature[1]
    return dataclasses.replace(first, iterations=pl.replan_iterations, learning_rate=pl.replan_learning_rate,
                               restarts=1, penalty=(mu / 10, mu), temperature=(10 * tau, tau))


def true_boxes(setup: Setup, scenario, now, n_steps: int):
    """The intruders' TRUE boxes from scenario step `now` on, on the plan grid: centres and
    half-sizes (I, n_steps/step + 1, d) m (`Setup.intruder_half`, swept like
    `intruder_boxes`); past the scenario's end the last position holds."""
    cfg = setup.scenario
    at = jnp.clip(now + jnp.arange(n_steps + 1), 0, cfg.horizon)
    centre = jnp.swapaxes(scenario.intruder[at, :, : cfg.dim], 0, 1)  # (I, n+1, d)
    half = jnp.broadcast_to(jnp.asarray(setup.intruder_half(), centre.dtype), centre.shape)
    return swept(centre, half, setup.planner.step)


class Loop(NamedTuple):
    """How a closed loop plans ONE instance: first(inst, key) -> (the plan `Relaxed`, the
    memory of it the next re-plan starts from); again(inst, memory, key) -> the same."""

    first: Callable
    again: Callable


def _relax_loop(setup: Setup, r: int) -> Loop:
    """The relaxation's loop: the first plan from `first_restarts` guesses; each re-plan
    from the last plan's w shifted r plan steps on (its last r steps steered to the goal),
    at the earliest arrivals and its own, and `replan_restarts` - 1 fresh guesses."""
    pl, first_cfg, warm_cfg = setup.planner, first_config(setup), warm_config(setup)

    def first(inst, key):
        result, w = refine(first_cfg, inst, initial(first_cfg, inst, key))
        return result, (w, result.states[:, -1], result.arrival_step)

    def again(inst, memory, key):
        w, end, arrival = memory
        tail = jax.vmap(lambda s0, goal: steered(warm_cfg, s0, goal[None], goal, r))(end, inst.goal)
        w, arrival = jnp.concatenate([w[:, r:], unforce(warm_cfg, tail)], 1), arrival - r
        earliest = earliest_arrival(warm_cfg, inst)
        # the previous plan's own arrival (never: as late as the first plan's last candidate)
        keep = jnp.where(arrival < 0, earliest + max(pl.arrival_offsets), jnp.maximum(arrival, earliest))
        arrivals = jnp.stack([earliest + k for k in pl.arrival_offsets] + [keep])
        # the warm start, and fresh guesses from the current states: a gradient cannot turn
        # a plan head-on into a box to either side of it, a guess on that side can
        guesses = initial(dataclasses.replace(warm_cfg, restarts=pl.replan_restarts), inst, key)
        result, w = refine(warm_cfg, inst, jnp.concatenate([w[None], guesses[1:]]), arrivals, incumbent=w)
        return result, (w, result.states[:, -1], result.arrival_step)

    return Loop(first, again)


def _choice_loop(setup: Setup, r: int) -> Loop:
    """The discrete-choice planner's loop: the first plan is `choice.plan`'s; each re-plan
    is `choice.replan` from the last plan's forces shifted r plan steps on (its last r steps
    steered to the goal), rolled out from the current states."""
    cfg, choice_cfg = scenario_config(setup), choice.ChoiceConfig()

    def first(inst, key):
        result = choice.plan(cfg, choice_cfg, inst, key, polish=False).plan
        return result, (result.controls, result.states[:, -1])

    def again(inst, memory, key):
        controls, end = memory
        tail = jax.vmap(lambda s0, goal: steered(cfg, s0, goal[None], goal, r))(end, inst.goal)
        shifted = plan_of(cfg, inst, jnp.concatenate([controls[:, r:], tail], 1))
        result = choice.replan(cfg, choice_cfg, inst, shifted, key).plan
        return result, (result.controls, result.states[:, -1])

    return Loop(first, again)


def plan(setup: Setup, scenario, track_, received, key) -> tuple[Trajectory, Planned]:
    """Fly ONE scenario closed loop: (the flight (C, T+1, 2d) on the scenario grid, what
    the planner committed to). The committed `Planned` is the flown plan on the plan grid
    with, at every plan step, the intruder boxes of the re-plan that flew it (boxes that
    did not count then, being unknown or past the look-ahead, lie outside the airspace),
    every pop-up from its reveal step and `until` = T: its exact violation is the flight
    against what the planner knew when it committed to each step, and it certifies as
    any plan does."""
    cfg, pl, step = setup.scenario, setup.planner, setup.planner.step
    T, r = plan_horizon(cfg, step), replan_steps(setup)
    L = lookahead_steps(cfg, step, pl.lookahead)
    oracle = pl.oracle
    first_cfg = first_config(setup)
    loop = (_choice_loop if pl.name == "choice" else _relax_loop)(setup, r)
    seen = jnp.cumsum(received.astype(jnp.int32), 0) > 0  # (T·step+1, I): reported by then
    n_boxes = scenario.box_lo.shape[0]

    def instance_at(now, state) -> Instance:
        """The problem at scenario step `now`: current states, pop-ups revealed by now (from
        plan step 1), the intruders' boxes as predicted now."""
        if oracle:
            boxes, known = true_boxes(setup, scenario, now, cfg.horizon), scenario.intruder_active
        else:
            boxes = planned_boxes(setup, track_, now)
            known = seen[now]
        inst = from_scenario(setup, scenario, boxes, known)
        revealed = scenario.popup_active & (scenario.popup_reveal <= now)
        # the window's steps past the scenario's end are never flown: an intruder predicted
        # across a goal after the end must not keep a UAV from arriving
        until = jnp.minimum(inst.moving_until, (cfg.horizon - now) // step)
        return dataclasses.replace(inst, start=state, box_active=inst.box_active.at[n_boxes:].set(revealed),
                                   box_from=inst.box_from.at[n_boxes:].set(1), moving_until=until)

    def committed(inst: Instance):
        """The intruder boxes (centres, half-sizes before the corner margin; (I, r, d) each)
        this re-plan commits the next r plan steps to."""
        counts = (jnp.arange(1, r + 1) <= L)[None, :, None] & inst.moving_active[:, None, None]
        lo, hi = inst.moving_lo[:, 1 : r + 1], inst.moving_hi[:, 1 : r + 1]
        return jnp.where(counts, (lo + hi) / 2, ABSENT), jnp.where(counts, (hi - lo) / 2 - margin, 1.0)

    def replan(carry, i):
        state, memory = carry
        inst = instance_at(i * r * step, state)
        result, memory = loop.again(inst, memory, jax.random.fold_in(key, i))
        return fly(state, result, memory, inst)

    def fly(state, result, memory, inst):
        controls = result.controls[:, :r]
        fine = jnp.repeat(controls, step, axis=1)
        state = jax.vmap(lambda s0, u: rollout(ad, bd, s0, u)[-1])(state, fine)
        return (state, memory), (controls, *committed(inst))

    ad, bd = discretize(cfg.dim, cfg.dt, cfg.vehicle.mass, cfg.vehicle.damping)
    margin = corner_margin(cfg, setup.safety, step)
    n = -(-T // r)
    inst0 = instance_at(0, scenario.uav_start)
    result0, memory0 = loop.first(inst0, key)
    carry, first = fly(scenario.uav_start, result0, memory0, inst0)
    _, rest = jax.lax.scan(replan, carry, jnp.arange(1, n))
    joined = [jnp.concatenate([a[None], b]) for a, b in zip(first, rest)]  # (n, C | I, r, d) each
    controls, centre, half = (jnp.moveaxis(a, 0, 1).reshape(a.shape[1], n * r, -1)[:, :T] for a in joined)
    fine = jnp.repeat(controls, step, axis=1)
    flight = Trajectory(jax.vmap(lambda s0, u: rollout(ad, bd, s0, u))(scenario.uav_start, fine), fine)

    # step 0 is never checked (the start is given): any box will do there
    centre, half = (jnp.concatenate([a[:, :1], a], 1) for a in (centre, half))
    known = scenario.intruder_active if oracle else seen[-1]
    inst = from_scenario(setup, scenario, (centre, half), known)
    inst = dataclasses.replace(inst, moving_until=jnp.full_like(inst.moving_until, T))
    flown = plan_of(dataclasses.replace(first_cfg, moving_steps=None), inst, controls)
    return flight, Planned(inst, flown, centre, half, known, jnp.asarray(T, jnp.int32), jnp.asarray(n, jnp.int32))
