"""The batched planner as discrete choice + one exact convex solve (docs/models.md,
"Discrete choice + one convex solve").

ONE instance at a time (vmap at the edge). Candidate paths come from a SHORT relaxation
(`relax.descents`: `homotopies` starts × `arrival_offsets`, `descent_iterations` steps,
every descent kept, not only the best); each path gives a discrete choice: per box and
step the face with the most room, per vehicle pair and step the separation face with the
most room, per step the H-gon face of its velocity for the minimum speed (`choice_of`).
Then every candidate of the instance is solved in the same batch (`fixed.solve`), in rounds:
1. the path's faces with the goal held at T only, each `pull` weight pulling the plan to
   its goal (Σ_t |p_t - g|₁): as early as those faces let it get there;
2. the faces that plan keeps (they hold there, so the choice is feasible) and its arrival
   step, and one step later (room for the margin), at least fuel: the MILP's own cost;
3. (and each further round) read back again, one step earlier where the plan held;
and a mixed candidate takes each vehicle's cheapest candidate that keeps its own
constraints. Rounds after the first start warm. The cheapest candidate whose plan meets
every constraint exactly (no margin) wins; an instance with none flies its least-violating
candidate, reported as infeasible.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp

from ..sim.dynamics import hgon_normals
from . import fixed
from .relax import Instance, Relaxed, RelaxConfig, _faces, _force, _pairs, descents, initial, plan_of, violations


@dataclass(frozen=True)
class ChoiceConfig:
    """Static settings of the planner.

    homotopies: the short relaxation's starts (`relax.initial`: the straight line, past
    the crossed boxes on either side, random via points); arrival_offsets: its candidate
    arrival steps after each vehicle's earliest; descent_iterations: its Adam steps;
    pull 1/m: the first round's weights on Σ|p_t - g|₁ (each a candidate of its own);
    rounds (>= 2): solve rounds (see the module docstring); solver: the LP solve of the
    first round (`fixed.SolverConfig`); warm_iterations: ADMM steps of the later rounds,
    which start from the previous round's iterate.
    """

    homotopies: int = 3
    arrival_offsets: tuple[int, ...] = (0, 2)
    descent_iterations: int = 100
    pull: tuple[float, ...] = (1.0, 10.0)
    rounds: int = 3
    solver: fixed.SolverConfig = field(default_factory=fixed.SolverConfig)
    warm_iterations: int = 200

    def __post_init__(self):
        def bad(name, reason):
            raise ValueError(f"choice.{name}: {reason}, got {getattr(self, name)}")

        if self.homotopies < 1:
            bad("homotopies", "must be >= 1")
        if not self.arrival_offsets or min(self.arrival_offsets) < 0:
            bad("arrival_offsets", "must be a nonempty list of steps >= 0")
        if self.descent_iterations < 1:
            bad("descent_iterations", "must be >= 1")
        if not self.pull or not all(p > 0 for p in self.pull):
            bad("pull", "must be a nonempty list of weights > 0 (1/m)")
        if self.rounds < 2:
            bad("rounds", "must be >= 2")
        if self.warm_iterations < 1:
            bad("warm_iterations", "must be >= 1")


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


def _solved(cfg: RelaxConfig, solver: fixed.SolverConfig, inst: Instance, choice: fixed.Choice, warm=None, pull=0.0):
    forces, warm = fixed.solve(cfg, solver, inst, choice, warm, pull)
    return plan_of(cfg, inst, forces), warm


def plan(cfg: RelaxConfig, choice_cfg: ChoiceConfig, inst: Instance, key) -> Chosen:
    """The planner's best plan for ONE instance (see the module docstring)."""
    d, T = cfg.dim, cfg.horizon
    short = dataclasses.replace(cfg, iterations=choice_cfg.descent_iterations, restarts=choice_cfg.homotopies,
                                arrival_offsets=choice_cfg.arrival_offsets)
    paths = jax.vmap(lambda w: plan_of(cfg, inst, _force(cfg, w)))(descents(short, inst, initial(short, inst, key)))
    read = jax.vmap(lambda r, a: choice_of(cfg, inst, r.states[..., :d], r.states[..., d:], a))
    solve = jax.vmap(lambda c, w, pull: _solved(cfg, choice_cfg.solver, inst, c, w, pull))
    warm_solver = dataclasses.replace(choice_cfg.solver, iterations=choice_cfg.warm_iterations)
    resolve = jax.vmap(lambda c, w, pull: _solved(cfg, warm_solver, inst, c, w, pull))
    join = lambda *trees: jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *trees)

    # 1: the paths' faces, the goal held at T only, pulled to the goal: as early as they let
    pulls = jnp.asarray(choice_cfg.pull)
    paths = jax.tree_util.tree_map(lambda a: jnp.repeat(a, pulls.shape[0], axis=0), paths)
    latest = jnp.full(paths.arrival_step.shape, T, jnp.int32)
    pulled, warms = solve(read(paths, latest), None, jnp.tile(pulls, latest.shape[0] // pulls.shape[0]))
    # 2: the faces that plan keeps, its arrival (and one step later, for the margin), least fuel
    arrived = jnp.where(pulled.arrival_step < 0, T, pulled.arrival_step)
    choices = join(read(pulled, arrived), read(pulled, jnp.minimum(arrived + 1, T)))
    plans, warms = resolve(choices, join(warms, warms), jnp.zeros(choices.arrival.shape[0]))
    every_plan, every_choice = plans, choices
    for _ in range(choice_cfg.rounds - 2):
        # read back again, one step earlier for every vehicle where the plan held
        earlier = jnp.where((plans.violation <= 0)[:, None], jnp.maximum(choices.arrival - 1, 1), choices.arrival)
        choices = read(plans, earlier)
        plans, warms = resolve(choices, warms, jnp.zeros(earlier.shape[0]))
        every_plan, every_choice = join(every_plan, plans), join(every_choice, choices)
    # the mix: each vehicle's own cheapest candidate that keeps its own constraints
    own = jax.vmap(lambda r: violations(cfg, inst, r.states, r.controls)[0])(every_plan)  # (N, C)
    late = jnp.where(every_plan.arrival_step < 0, T + 1, every_plan.arrival_step)
    pick = jnp.argmin(jnp.where(own <= 0, 0.0, 1e6 + own) + late, axis=0)  # (C,)
    vehicles = jnp.arange(pick.shape[0])
    states = every_plan.states[pick, vehicles]
    mixed = choice_of(cfg, inst, states[..., :d], states[..., d:], every_choice.arrival[pick, vehicles])
    mixed_plan, _ = _solved(cfg, choice_cfg.solver, inst, mixed)
    add = lambda tree, one: jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b[None]]), tree, one)
    plans, choices = add(every_plan, mixed_plan), add(every_choice, mixed)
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
