"""Where the JAX planners start from, for ONE instance: the relaxation's variables (forces
inside their limits by construction), a lower bound on each vehicle's arrival, the
steering law flown through via points, and the restarts' via points, the nearer and the
farther side of the boxes a straight route crosses."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..sim.dynamics import discretize
from .baseline import steer
from .instance import Instance, RelaxConfig


def to_force(cfg: RelaxConfig, w: jax.Array) -> jax.Array:
    """Unconstrained w (..., d) -> a force inside the limits (..., d) N."""
    lim = cfg.vehicle
    xy = lim.f_max * w[..., :2] / jnp.sqrt(1.0 + jnp.sum(w[..., :2] ** 2, -1, keepdims=True))
    if cfg.dim == 2:
        return xy
    mid, half = (lim.fz_max + lim.fz_min) / 2, (lim.fz_max - lim.fz_min) / 2
    return jnp.concatenate([xy, mid + half * jnp.tanh(w[..., 2:])], -1)


def unforce(cfg: RelaxConfig, f: jax.Array) -> jax.Array:
    """The w that gives force f (inverse of `to_force`, f pulled slightly inside)."""
    lim = cfg.vehicle
    r = f[..., :2] / lim.f_max
    r = r * jnp.minimum(1.0, 0.95 / jnp.maximum(jnp.linalg.norm(r, axis=-1, keepdims=True), 1e-12))
    xy = r / jnp.sqrt(1.0 - jnp.sum(r**2, -1, keepdims=True))
    if cfg.dim == 2:
        return xy
    mid, half = (lim.fz_max + lim.fz_min) / 2, (lim.fz_max - lim.fz_min) / 2
    return jnp.concatenate([xy, jnp.arctanh(jnp.clip((f[..., 2:] - mid) / half, -0.95, 0.95))], -1)


def earliest_arrival(cfg: RelaxConfig, inst: Instance) -> jax.Array:
    """(C,) a lower bound on each vehicle's arrival step: the horizontal distance to the
    goal window at the speed limit or, in 3-D, the vertical one at the climb or descent
    limit, whichever takes longer (the default UAV climbs at 5 m/s and cruises at 35: near the goal,
    a climb left to do is what decides when it can arrive)."""
    lim = cfg.vehicle
    gap = inst.goal - inst.start[:, : cfg.dim]
    steps = (jnp.sqrt(jnp.sum(jnp.square(gap[:, :2]), -1)) - lim.goal_tolerance) / (lim.v_max * cfg.dt)
    if cfg.dim == 3:
        rate = jnp.where(gap[:, 2] > 0, lim.vz_max, -lim.vz_min)
        steps = jnp.maximum(steps, (jnp.abs(gap[:, 2]) - lim.goal_tolerance) / (rate * cfg.dt))
    return jnp.clip(jnp.ceil(steps), 0, cfg.horizon).astype(jnp.int32)


def steered(cfg: RelaxConfig, s0: jax.Array, via: jax.Array, goal: jax.Array, n_steps: int) -> jax.Array:
    """Forces (n_steps, d) N of ONE vehicle from state s0 (2d,): fly at each via point
    (V, d) in turn, then at the goal, braking in time (the `straight` planner's law)."""
    lim, d = cfg.vehicle, cfg.dim
    ad, bd = discretize(d, cfg.dt, lim.mass, lim.damping)
    cruise = 0.97 * lim.v_max
    targets = jnp.concatenate([via, goal[None]])

    def step(carry, _):
        s, k = carry
        p = s[:d]
        for _ in range(via.shape[0]):  # a via point counts as passed within a step's flight of it
            k = k + ((k < via.shape[0]) & (jnp.sqrt(jnp.sum((targets[k] - p) ** 2)) <= cruise * cfg.dt))
        # no faster than what covers the distance left in one step, (v + v')/2 dt <= d:
        # on a coarse plan grid the steering law alone overshoots the goal every step
        left = jnp.maximum(jnp.sqrt(jnp.sum((goal - p) ** 2)) - 0.5 * lim.goal_tolerance, 0.0)
        near = jnp.maximum(2 * left / cfg.dt - jnp.sqrt(jnp.sum(s[d:] ** 2)), 0.0)
        f = steer(lim, cfg.dt, p, s[d:], targets[k], goal, jnp.minimum(cruise, near))
        return (ad @ s + bd @ f, k), f

    return jax.lax.scan(step, (s0, jnp.int32(0)), None, length=n_steps)[1]


def initial(cfg: RelaxConfig, inst: Instance, key) -> jax.Array:
    """w of every restart (R, C, T, d): `steered` by via points. Restart 0 flies the
    straight line; the others fly at a via point halfway, off the line by ±`spread` × the
    route length at random, so that the restarts start on different sides of the boxes in
    the way, except that for a vehicle whose straight route crosses boxes restart 1 passes
    them on the nearer side and restart 2 on the other (`_beside`): a box near the start
    is seldom cleared by a random via point halfway along, and the gradient cannot turn a
    plan that runs through a box's middle to either side of it. A vehicle with waypoints
    flies them first, in their order, and these via points are then those of its last leg,
    from its last waypoint to its goal."""
    d, W = cfg.dim, inst.waypoint.shape[1]
    C = inst.start.shape[0]
    last = jnp.argmax(jnp.where(inst.waypoint_active, jnp.arange(W), -1), -1)  # (C,)
    # where the last leg begins
    leg = jnp.where(jnp.any(inst.waypoint_active, -1)[:, None], inst.waypoint[jnp.arange(C), last], inst.start[:, :d])
    route = inst.goal - leg
    length = jnp.sqrt(jnp.sum(route[:, :2] ** 2, -1, keepdims=True) + 1e-9)
    lateral = jnp.concatenate([jnp.stack([-route[:, 1], route[:, 0]], -1) / length, jnp.zeros_like(route[:, 2:])], -1)
    offset = cfg.spread * jax.random.uniform(key, (cfg.restarts, C, 1), minval=-1.0, maxval=1.0)
    offset = offset.at[0].set(0.0)
    via = leg[None] + 0.5 * route[None] + offset * length[None] * lateral[None]  # (R, C, d)
    via = jnp.repeat(via[:, :, None], 2, axis=2)  # (R, C, 2, d): both at the one via point
    crosses, sides = jax.vmap(lambda s, g: _beside(cfg, inst, s, g))(leg, inst.goal)  # (C,), (2, C, 2, d)
    n = min(2, cfg.restarts - 1)
    via = via.at[1 : 1 + n].set(jnp.where(crosses[None, :, None, None], jnp.moveaxis(sides, 1, 0)[:n], via[1 : 1 + n]))
    # the waypoints first; an unused slot at the next via point, passed with it
    waypoints = jnp.where(inst.waypoint_active[None, ..., None], inst.waypoint[None], via[:, :, :1])  # (R, C, W, d)
    via = jnp.concatenate([waypoints, via], 2)
    fly = lambda s0, v, goal: steered(cfg, s0, v, goal, cfg.horizon)
    forces = jax.vmap(lambda v: jax.vmap(fly)(inst.start, v, inst.goal))(via)
    return unforce(cfg, forces)


def _beside(cfg: RelaxConfig, inst: Instance, start: jax.Array, goal: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Whether ONE vehicle's straight route start -> goal (d,) m crosses any active box
    horizontally, and the via points (2 sides, 2, d) m of a route that passes every box it
    crosses (as one obstacle: boxes touch or overlap) on the nearer side, then of one on
    the farther side: across the route a tenth of the route length beyond the boxes'
    farthest extent, where the first of them begins along the route and where the last
    ends, at the route's height."""
    d = cfg.dim
    route = goal - start
    length = jnp.sqrt(jnp.sum(route[:2] ** 2) + 1e-9)
    lo, hi = inst.box_lo[:, :2], inst.box_hi[:, :2]  # (B, 2), with the corner margin
    # the slab test: the segment's parameter range inside each box, per axis
    safe = jnp.where(jnp.abs(route[:2]) < 1e-9, 1e-9, route[:2])
    t1, t2 = (lo - start[:2]) / safe, (hi - start[:2]) / safe
    enter, leave = jnp.max(jnp.minimum(t1, t2), -1), jnp.min(jnp.maximum(t1, t2), -1)
    crosses = inst.box_active & (enter <= leave) & (leave >= 0) & (enter <= 1)
    centre, half = (lo + hi) / 2 - start[:2], (hi - lo) / 2
    along_unit, across = route[:2] / length, jnp.array([-route[1], route[0]]) / length
    offset, reach = centre @ across, half @ jnp.abs(across)  # (B,) m across the route
    left = jnp.max(jnp.where(crosses, offset + reach, -jnp.inf), initial=-jnp.inf) + 0.1 * length
    right = jnp.min(jnp.where(crosses, offset - reach, jnp.inf), initial=jnp.inf) - 0.1 * length
    middle, extent = centre @ along_unit, half @ jnp.abs(along_unit)  # (B,) m along the route
    first = jnp.clip(jnp.min(jnp.where(crosses, middle - extent, jnp.inf), initial=jnp.inf), 0.0, length)
    last = jnp.clip(jnp.max(jnp.where(crosses, middle + extent, -jnp.inf), initial=-jnp.inf), 0.0, length)
    along = jnp.stack([first, last]) / length  # (2,) fractions of the route
    sideways = jnp.stack([left, right])
    # 0, not ±inf, where nothing is crossed: `initial` discards these via points then, but
    # their gradient would still be 0·inf = NaN through the via point's position
    sideways = jnp.where(jnp.any(crosses), jnp.where(-right < left, sideways[::-1], sideways), 0.0)  # nearer first
    xy = start[:2] + along[None, :, None] * route[:2] + sideways[:, None, None] * across  # (2, 2, 2)
    z = jnp.broadcast_to((start[2:] + along[:, None] * route[2:])[None], (2, 2, d - 2))
    return jnp.any(crosses), jnp.concatenate([xy, z], -1)
