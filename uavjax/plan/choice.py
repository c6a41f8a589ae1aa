"""The batched planner as discrete choice + one exact convex solve (docs/models.md,
"Discrete choice + one convex solve").

ONE instance at a time (vmap at the edge). Candidate discrete choices come from guide
paths: per homotopy (the straight route, past the boxes it crosses on the nearer side and
on the far side, as `relax._beside` draws them, and random via points), a polyline from the
start through its via points to the goal, flown at constant speed so as to arrive at each
candidate arrival step (the route's length at the speed limit, plus `arrival_offsets`).
Each guide gives its choice: per box and step the face with the most room, per vehicle
pair and step the separation face with the most room, per step the H-gon face of the
guide's velocity for the minimum speed. Every candidate of the instance is solved in the
same batch (`fixed.solve`); then each candidate's choice is read again from its own solved
plan (the faces that hold there: the plan stays feasible, so a re-solve can only lower its
cost) and a mixed candidate takes each vehicle's cheapest own-feasible candidate; both are
solved once more, warm. The cheapest candidate whose plan passes the exact constraints
(no margin) wins; an instance with none flies its least-violating candidate, reported as
infeasible.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp

from ..sim.dynamics import hgon_normals
from . import fixed
from .relax import Instance, Relaxed, RelaxConfig, _beside, _faces, _pairs, plan_of, violations


@dataclass(frozen=True)
class ChoiceConfig:
    """Static settings of the planner.

    homotopies: guide routes per vehicle (>= 1: the straight one; 2, 3: past the crossed
    boxes on the nearer and the far side; more: random via points `spread` × the route
    length off the middle of the straight route); arrival_offsets: steps added to each
    guide's earliest arrival (its length at the speed limit); solver: the LP solve;
    rounds: 1 solves the guides' choices only, 2 also the choices read back from those
    plans and the per-vehicle mix (warm-started); seed: the random via points' stream.
    """

    homotopies: int = 3
    arrival_offsets: tuple[int, ...] = (1, 2, 3)
    spread: float = 0.4
    rounds: int = 2
    solver: fixed.SolverConfig = field(default_factory=fixed.SolverConfig)

    def __post_init__(self):
        if self.homotopies < 1:
            raise ValueError(f"choice.homotopies: must be >= 1, got {self.homotopies}")
        if not self.arrival_offsets or min(self.arrival_offsets) < 0:
            raise ValueError(f"choice.arrival_offsets: must be a nonempty list of steps >= 0, got {self.arrival_offsets}")
        if self.rounds < 1:
            raise ValueError(f"choice.rounds: must be >= 1, got {self.rounds}")


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Chosen:
    """The planner's answer for ONE instance: plan, the best candidate's plan (its cost and
    exact violation; `Relaxed`); feasible: () bool, whether it meets every constraint
    exactly (violation 0); choice: the discrete choice it was solved for; candidates: ()
    int, how many were solved; feasible_candidates: () int, how many of them held."""

    plan: Relaxed
    feasible: jax.Array
    choice: fixed.Choice
    candidates: jax.Array
    feasible_candidates: jax.Array


def via_points(cfg: RelaxConfig, choice_cfg: ChoiceConfig, inst: Instance, key) -> jax.Array:
    """(R, C, 2, d) m the guides' via points: homotopy 0 the straight route (both via
    points on it), 1 and 2 past the boxes it crosses on the nearer and the far side
    (`relax._beside`; straight where it crosses none), the rest random via points halfway."""
    d, R = cfg.dim, choice_cfg.homotopies
    start, goal = inst.start[:, :d], inst.goal
    route = goal - start
    length = jnp.sqrt(jnp.sum(route[:, :2] ** 2, -1, keepdims=True) + 1e-9)
    lateral = jnp.concatenate([jnp.stack([-route[:, 1], route[:, 0]], -1) / length, jnp.zeros_like(route[:, 2:])], -1)
    offset = choice_cfg.spread * jax.random.uniform(key, (R, route.shape[0], 1), minval=-1.0, maxval=1.0)
    offset = offset.at[0].set(0.0)
    middle = start[None] + 0.5 * route[None] + offset * length[None] * lateral[None]  # (R, C, d)
    via = jnp.stack([middle, middle], 2)
    straight = jnp.stack([start + route / 3, start + 2 * route / 3], 1)  # (C, 2, d)
    via = via.at[0].set(straight)
    crosses, sides = jax.vmap(lambda s, g: _beside(cfg, inst, s, g))(start, goal)  # (C,), (C, 2, 2, d)
    n = min(2, R - 1)
    beside = jnp.where(crosses[:, None, None, None], sides, straight[:, None])  # (C, 2 sides, 2, d)
    return via.at[1 : 1 + n].set(jnp.moveaxis(beside, 1, 0)[:n])


def guide(cfg: RelaxConfig, start: jax.Array, via: jax.Array, goal: jax.Array, arrival) -> jax.Array:
    """ONE vehicle's guide positions (T+1, d) m: the polyline start -> via (V, d) -> goal
    flown at constant speed, reaching the goal at step `arrival` and holding it."""
    points = jnp.concatenate([start[None], via, goal[None]])
    legs = jnp.sqrt(jnp.sum(jnp.diff(points, axis=0) ** 2, -1) + 1e-12)
    ends = jnp.concatenate([jnp.zeros(1), jnp.cumsum(legs)])
    along = ends[-1] * jnp.minimum(jnp.arange(cfg.horizon + 1) / jnp.maximum(arrival, 1), 1.0)
    leg = jnp.clip(jnp.searchsorted(ends, along, side="right") - 1, 0, legs.shape[0] - 1)
    frac = jnp.clip((along - ends[leg]) / legs[leg], 0.0, 1.0)[:, None]
    return points[leg] + frac * (points[leg + 1] - points[leg])


def earliest(cfg: RelaxConfig, start: jax.Array, via: jax.Array, goal: jax.Array) -> jax.Array:
    """() int the first step ONE vehicle could reach its goal window along the polyline
    start -> via -> goal at the speed limit (horizontal length; in 3-D also the climb)."""
    lim = cfg.vehicle
    points = jnp.concatenate([start[None], via, goal[None]])
    steps = (jnp.sum(jnp.sqrt(jnp.sum(jnp.diff(points[:, :2], axis=0) ** 2, -1))) - lim.goal_tolerance) / (
        lim.v_max * cfg.dt)
    if cfg.dim == 3:
        gap = goal[2] - start[2]
        steps = jnp.maximum(steps, (jnp.abs(gap) - lim.goal_tolerance) / (jnp.where(gap > 0, lim.vz_max, -lim.vz_min) * cfg.dt))
    return jnp.clip(jnp.ceil(steps), 1, cfg.horizon).astype(jnp.int32)


def choice_of(cfg: RelaxConfig, inst: Instance, positions: jax.Array, velocities: jax.Array, arrival) -> fixed.Choice:
    """The choice a path takes: positions, velocities (C, T+1, d) at steps 0..T; arrival
    (C,) int. Per box, pair and step the face with the most room; the H-gon face the
    velocity points along for the minimum speed."""
    p = positions[:, None]
    static = _faces(inst.box_lo[None, :, None] - p, p - inst.box_hi[None, :, None])
    moving = _faces(inst.moving_lo[None] - p, p - inst.moving_hi[None])
    box_face = jnp.argmax(jnp.concatenate([static, moving], 1), -1)[:, :, 1:]
    i, j = _pairs(positions.shape[0])
    gap = positions[i, 1:] - positions[j, 1:]
    separation_face = jnp.argmax(_faces(-gap, gap), -1)
    speed_face = jnp.argmax(velocities[:, 1:, :2] @ hgon_normals(cfg.vehicle.n_faces).T, -1)
    return fixed.Choice(box_face.astype(jnp.int32), separation_face.astype(jnp.int32),
                        jnp.asarray(arrival, jnp.int32), speed_face.astype(jnp.int32))


def _solved(cfg: RelaxConfig, solver: fixed.SolverConfig, inst: Instance, choice: fixed.Choice, warm=None):
    forces, warm = fixed.solve(cfg, solver, inst, choice, warm)
    return plan_of(cfg, inst, forces), warm


def plan(cfg: RelaxConfig, choice_cfg: ChoiceConfig, inst: Instance, key) -> Chosen:
    """The planner's best plan for ONE instance (see the module docstring)."""
    d = cfg.dim
    via = via_points(cfg, choice_cfg, inst, key)  # (R, C, 2, d)
    first = jax.vmap(jax.vmap(lambda s, v, g: earliest(cfg, s, v, g)), in_axes=(None, 0, None))(
        inst.start[:, :d], via, inst.goal)  # (R, C)
    offsets = jnp.asarray(choice_cfg.arrival_offsets)
    arrivals = jnp.minimum(first[:, None] + offsets[None, :, None], cfg.horizon)  # (R, K, C)
    arrivals = arrivals.reshape(-1, arrivals.shape[-1])
    via = jnp.repeat(via, len(choice_cfg.arrival_offsets), axis=0)  # (R K, C, 2, d)
    paths = jax.vmap(jax.vmap(lambda s, v, g, a: guide(cfg, s, v, g, a), in_axes=(0, 0, 0, 0)), in_axes=(None, 0, None, 0))(
        inst.start[:, :d], via, inst.goal, arrivals)  # (R K, C, T+1, d)
    velocities = jnp.gradient(paths, cfg.dt, axis=2)
    velocities = velocities.at[:, :, 0].set(inst.start[None, :, d:])
    choices = jax.vmap(lambda p, v, a: choice_of(cfg, inst, p, v, a))(paths, velocities, arrivals)
    solve = jax.vmap(lambda c, w: _solved(cfg, choice_cfg.solver, inst, c, w))
    plans, warms = solve(choices, None)
    join = lambda a, b: jnp.concatenate([a, b])
    every_plan, every_choice = plans, choices
    for _ in range(choice_cfg.rounds - 1):
        # each candidate's choice read back from its own plan: the faces that hold there
        again = jax.vmap(lambda r, c: choice_of(cfg, inst, r.states[..., :d], r.states[..., d:], c.arrival))(plans, choices)
        plans, warms = solve(again, warms)
        choices = again
        every_plan = jax.tree_util.tree_map(join, every_plan, plans)
        every_choice = jax.tree_util.tree_map(join, every_choice, choices)
    if choice_cfg.rounds > 1:
        # the mix: each vehicle's own cheapest candidate that keeps its own constraints
        own = jax.vmap(lambda r: violations(cfg, inst, r.states, r.controls)[0])(every_plan)  # (N, C)
        late = jnp.where(every_plan.arrival_step < 0, cfg.horizon + 1, every_plan.arrival_step)
        pick = jnp.argmin(jnp.where(own <= 0, 0.0, 1e6 + own) + late, axis=0)  # (C,)
        vehicles = jnp.arange(pick.shape[0])
        states = every_plan.states[pick, vehicles]
        mixed = choice_of(cfg, inst, states[..., :d], states[..., d:], every_choice.arrival[pick, vehicles])
        mixed_plan, _ = _solved(cfg, choice_cfg.solver, inst, mixed)
        add = lambda a, b: jnp.concatenate([a, b[None]])
        every_plan = jax.tree_util.tree_map(add, every_plan, mixed_plan)
        every_choice = jax.tree_util.tree_map(add, every_choice, mixed)
    plans, choices = every_plan, every_choice
    held = plans.violation <= 0.0
    best = jnp.argmin(jnp.where(held, plans.cost, 1e9 + plans.violation))
    take = lambda tree: jax.tree_util.tree_map(lambda a: a[best], tree)
    return Chosen(take(plans), held[best], take(choices), jnp.asarray(held.shape[0], jnp.int32),
                  jnp.sum(held).astype(jnp.int32))


@partial(jax.jit, static_argnames=("cfg", "choice_cfg"))
def plan_batch(cfg: RelaxConfig, choice_cfg: ChoiceConfig, instances: Instance, key) -> Chosen:
    """`plan` over a batch of instances (leading axis), one key per instance."""
    keys = jax.random.split(key, instances.start.shape[0])
    return jax.vmap(lambda inst, k: plan(cfg, choice_cfg, inst, k))(instances, keys)
