"""A smooth relaxation of the plan's MILP, optimised by gradient descent (optax) under vmap.

ONE instance at a time (vmap at the edge). The instance is the MILP's own data
(`verify.Problem` fields, via `from_problem`, or straight from a JAX scenario via
`from_scenario`); the constraints are those of `verify.constraints`, relaxed:
- decision variables: unconstrained w (C, T, d); the force f = f_max w / sqrt(1 + |w|²)
  horizontally (inside the circle, so inside the force H-gon of 3.33) and
  fz = mid + half tanh(w_z) vertically, so the force limits always hold;
- arrival: not smoothed; every vehicle descends once per candidate arrival step (its
  earliest possible arrival + each of `arrival_offsets`), each candidate adding the hold
  constraint "inside the goal window from step a to T" (thesis 3.38) as a penalty;
- cost: ε Σ sqrt(f² + η) (fuel, 3.1) + μ Σ penalties: every other constraint is a squared
  hinge with a margin: speed H-gon and vertical speed, the minimum speed before arrival,
  the airspace, boxes and intruder boxes as a smooth max (τ log Σ exp(slack/τ)) over the
  face slacks, vehicle separation as a smooth max over axes, the formation;
- continuation: μ grows and τ shrinks geometrically over the iterations; several random
  restarts per instance run in the same vmap; each vehicle keeps its cheapest candidate
  that meets its own constraints (docs/models.md, "The relaxation").

What it builds on is re-exported here: the instance and its plan (`instance`), the starts
(`starts`), the exact rollout and constraint excess (`violations`); the planner step
(`open_loop`) and the sensitivities (`sensitivity`) build on it.
"""

from __future__ import annotations

import importlib
from functools import partial

import jax
import jax.numpy as jnp
import optax

from ..sim.dynamics import hgon_normals
from .instance import (STATIC_WEIGHT, Instance, Relaxed, RelaxConfig, config_for, from_problem, from_scenario,
                       stack, take, to_plan)
from .starts import earliest_arrival, initial, steered, to_force, unforce
from .violations import (arrival_steps, box_depths, box_excess, box_slacks, plan_of, states_of, vehicle_pairs,
                         violation, violations, waypoint_distances)

__all__ = ["STATIC_WEIGHT", "Instance", "Relaxed", "RelaxConfig", "arrival_steps", "box_depths", "box_excess",
           "config_for", "descents", "earliest_arrival", "from_problem", "from_scenario", "initial", "plan_of", "refine",
           "relax", "relax_batch", "stack", "steered", "take", "to_plan", "unforce", "violation", "violations"]


def _smooth_max(x, tau, axis=-1):
    return tau * jax.nn.logsumexp(x / tau, axis=axis)


def _loss(cfg: RelaxConfig, inst: Instance, w: jax.Array, arrive: jax.Array, mu, tau):
    """ε·fuel + μ·(squared hinges of every constraint), for a plan that must hold its goal
    window from step `arrive` (C,) on."""
    lim, d, T = cfg.vehicle, cfg.dim, cfg.horizon
    f = to_force(cfg, w)
    states = states_of(cfg, inst, f)
    p, v = states[:, 1:, :d], states[:, 1:, d:]
    m, hinge = cfg.margin, lambda x: jnp.square(jax.nn.relu(x))
    on = inst.active[:, None]
    steps = jnp.arange(1, T + 1)
    speed = v[..., :2] @ hgon_normals(lim.n_faces).T
    pen = jnp.sum(on[..., None] * hinge(speed - lim.v_max + 0.01))
    if d == 3:
        pen += jnp.sum(on * (hinge(v[..., 2] - lim.vz_max + 0.01) + hinge(lim.vz_min + 0.01 - v[..., 2])))
    if lim.v_min > 0:
        pen += jnp.sum((on & (steps[None] < arrive[:, None])) * hinge(lim.v_min + 0.01 - _smooth_max(speed, 0.1)))
    pen += jnp.sum(on[..., None] * (hinge(inst.position_min + m - p) + hinge(p - inst.position_max + m)))
    static, sm, moving, mm = box_slacks(cfg, inst, p)
    pen += (STATIC_WEIGHT if cfg.safety_first else 1.0) * jnp.sum(sm * hinge(m - _smooth_max(static, tau)))
    pen += jnp.sum(mm * hinge(m - _smooth_max(moving, tau)))
    i, j = vehicle_pairs(inst.start.shape[0])
    if i.size:
        dist = jnp.sqrt(jnp.square(p[i] - p[j]) + 1e-6) - inst.separation
        pen += jnp.sum((inst.active[i] & inst.active[j])[:, None] * hinge(m - _smooth_max(dist, tau)))
    if cfg.formation:
        form_margin = jnp.minimum(m, inst.formation_tolerance / 2)
        off = jnp.abs(p - p[:1] - inst.formation[:, None]) - inst.formation_tolerance + form_margin
        pen += jnp.sum((on & inst.formation_on[None, 1:])[..., None] * hinge(off))
    # each waypoint visited at its nearest step, smoothly (3.35)
    miss = waypoint_distances(inst, p) - lim.goal_tolerance + m  # (C, W, T)
    pen += jnp.sum((on & inst.waypoint_active) * hinge(-_smooth_max(-miss, tau)))
    hold = (on & (steps[None] >= arrive[:, None]))[..., None]
    pen += jnp.sum(hold * hinge(jnp.abs(p - inst.goal[:, None]) - lim.goal_tolerance + m))
    fuel = inst.fuel_weight * jnp.sum(on[..., None] * jnp.sqrt(jnp.square(f) + 1e-6))
    return fuel + mu * pen


def relax(cfg: RelaxConfig, inst: Instance, key) -> Relaxed:
    """The relaxation's best plan for ONE instance.

    Every restart (a homotopy guess) and every candidate arrival step (the vehicle's
    earliest possible arrival + each of `cfg.arrival_offsets`) is descended in the same
    vmap; each vehicle then takes its cheapest candidate that meets its own constraints,
    and when those pieces conflict (separation, formation) the best joint candidate wins.
    """
    return refine(cfg, inst, initial(cfg, inst, key))[0]


def descents(cfg: RelaxConfig, inst: Instance, starts: jax.Array, arrivals=None) -> jax.Array:
    """Every descent of `refine`, unranked: w (R K, C, T, d) of each start w (R, C, T, d)
    descended for each candidate arrival step (K, C) (default: `relax`'s)."""
    n = cfg.iterations
    frac = jnp.arange(n) / max(n - 1, 1)
    mus = cfg.penalty[0] * (cfg.penalty[1] / cfg.penalty[0]) ** frac
    taus = cfg.temperature[0] * (cfg.temperature[1] / cfg.temperature[0]) ** frac
    lim = cfg.vehicle
    rate = cfg.learning_rate / (lim.f_max / lim.mass * cfg.dt**2 * cfg.horizon**2 / 2)
    # a short second-moment memory: the penalty weight grows 1000-fold, and a long memory of
    # its early gradients would freeze the cost's small ones; eps_root keeps the gradient
    # THROUGH the descent finite where a second moment is 0 (an inactive vehicle's forces)
    opt = optax.adam(optax.cosine_decay_schedule(rate, n, alpha=0.1), b2=0.9, eps_root=1e-18)
    if arrivals is None:
        arrivals = earliest_arrival(cfg, inst)[None] + jnp.asarray(cfg.arrival_offsets)[:, None]
    arrivals = jnp.minimum(arrivals, cfg.horizon)

    def descend(w, arrive):
        grad = jax.grad(lambda w, mu, tau: _loss(cfg, inst, w, arrive, mu, tau))

        def step(carry, schedule):
            w, state = carry
            updates, state = opt.update(grad(w, *schedule), state, w)
            return (optax.apply_updates(w, updates), state), None

        return jax.lax.scan(step, (w, opt.init(w)), (mus, taus))[0][0]

    ws = jax.vmap(lambda w: jax.vmap(lambda a: descend(w, a))(arrivals))(starts)  # (R, K, C, T, d)
    return ws.reshape(-1, *ws.shape[2:])


def refine(cfg: RelaxConfig, inst: Instance, starts: jax.Array, arrivals=None, incumbent=None
           ) -> tuple[Relaxed, jax.Array]:
    """`relax` from given starts w (R, C, T, d) (a warm start: R = 1, the previous plan's
    w) instead of the straight line and random via points, for the candidate arrival steps
    `arrivals` (K, C) (default: `relax`'s): the best plan and its w (C, T, d). An
    `incumbent` w (C, T, d) is a candidate as it is, not descended, and wins ties: a
    re-plan keeps a plan that still holds rather than trade it for an equal one."""
    ws = descents(cfg, inst, starts, arrivals)
    if incumbent is not None:
        ws = jnp.concatenate([incumbent[None], ws])  # first: argmin keeps the first of equals
    parts = jax.vmap(lambda w: _result(cfg, inst, w))(ws)  # (R K, ...)
    own, _ = jax.vmap(lambda r: violations(cfg, inst, r.states, r.controls))(parts)
    held = lambda excess: excess <= 1e-9
    ranked = lambda excess: jnp.where(held(excess), 0.0, 1e6 + excess)
    def first(depth):
        """Safety first: any depth into a box outranks every other excess, the deeper the
        worse; a static box's or revealed pop-up's depth (..., 0) counts `STATIC_WEIGHT`
        times an intruder box's (..., 1); the depths are `cfg.near_term`'s."""
        predicted = jnp.where(depth[..., 1] <= cfg.prediction_tolerance, 0.0, depth[..., 1])
        deepest = jnp.maximum(STATIC_WEIGHT * depth[..., 0], predicted)
        return jnp.where(held(deepest), 0.0, 1e9 * (1.0 + deepest)) if cfg.safety_first else 0.0

    def depth_of(r):
        return jnp.stack(box_depths(cfg, inst, r.states[:, 1:, : cfg.dim], cfg.near_term), -1) * inst.active[:, None]

    depth = jax.vmap(depth_of)(parts)  # (R K, C, 2)
    # per vehicle: its cheapest candidate among those that keep its own constraints
    per_vehicle = first(depth) + ranked(own) + jnp.where(parts.arrival_step < 0, 1e3, parts.arrival_step)
    pick = jnp.argmin(per_vehicle, axis=0)  # (C,)
    mixed_w = ws[pick, jnp.arange(ws.shape[1])]
    mixed = _result(cfg, inst, mixed_w)
    joint = jnp.argmin(first(jnp.max(depth, -2)) + ranked(parts.violation) + parts.cost)
    best = jax.tree_util.tree_map(lambda a: a[joint], parts)
    use_mixed = held(mixed.violation) | (mixed.violation <= best.violation)
    if cfg.safety_first:
        mixed_depth, best_depth = first(jnp.max(depth_of(mixed), 0)), first(jnp.max(depth[joint], 0))
        use_mixed = jnp.where(mixed_depth == best_depth, use_mixed, mixed_depth < best_depth)
    choose = lambda a, b: jnp.where(use_mixed, a, b)
    return jax.tree_util.tree_map(choose, mixed, best), choose(mixed_w, ws[joint])


def _result(cfg: RelaxConfig, inst: Instance, w) -> Relaxed:
    return plan_of(cfg, inst, to_force(cfg, w))


@partial(jax.jit, static_argnames=("cfg",))
def relax_batch(cfg: RelaxConfig, instances: Instance, key) -> Relaxed:
    """`relax` over a batch of instances (leading axis), one key per instance."""
    keys = jax.random.split(key, instances.start.shape[0])
    return jax.vmap(lambda inst, k: relax(cfg, inst, k))(instances, keys)


# the planner step and the sensitivities build on the relaxation, so they load on first use
_BUILT_ON = {**dict.fromkeys(("Planned", "plan", "scenario_config"), "open_loop"),
             **dict.fromkeys(("encounter", "min_separation", "separation_sensitivity", "tracked_boxes", "true_path"),
                             "sensitivity")}


def __getattr__(name):
    if name in _BUILT_ON:
        return getattr(importlib.import_module(f".{_BUILT_ON[name]}", __package__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
