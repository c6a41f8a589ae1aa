"""A plan's exact rollout and its excess over the MILP's constraints (verify.constraints),
for ONE instance: what every JAX planner scores its candidates by, so that a plan flagged
as holding is one the exact check accepts."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from verify.kinematics import axis_dynamics

from ..sim.dynamics import hgon_normals
from .instance import Instance, Relaxed, RelaxConfig


def response(cfg: RelaxConfig) -> tuple[np.ndarray, np.ndarray]:
    """The exact ZOH rollout (thesis 3.23) of one axis as matrices: x_t = Φ_t x_0 + Σ_s G_ts f_s
    with x = [p, v]. Φ: (T+1, 2, 2); G: (T+1, T, 2), zero for s >= t. Every axis shares them
    (the dynamics are per axis), so a whole rollout is one contraction, not a scan."""
    lim, T = cfg.vehicle, cfg.horizon
    ax = axis_dynamics(cfg.dt, lim.mass, lim.damping)  # the verifier's own step
    ad = np.array([[1.0, float(ax.a_pv)], [0.0, float(ax.a_vv)]])
    bd = np.array([float(ax.b_p), float(ax.b_v)])
    phi = np.stack([np.linalg.matrix_power(ad, t) for t in range(T + 1)])
    g = np.zeros((T + 1, T, 2))
    for t in range(1, T + 1):
        for s in range(t):
            g[t, s] = phi[t - 1 - s] @ bd
    return phi, g


def states_of(cfg: RelaxConfig, inst: Instance, f: jax.Array) -> jax.Array:
    """States (C, T+1, 2d) of every vehicle for forces f (C, T, d)."""
    d = cfg.dim
    phi, g = response(cfg)
    p0, v0 = inst.start[:, None, :d], inst.start[:, None, d:]
    free = [phi[None, :, i, 0, None] * p0 + phi[None, :, i, 1, None] * v0 for i in range(2)]
    forced = jnp.einsum("tsi,csk->ictk", jnp.asarray(g, f.dtype), f)
    return jnp.concatenate([free[0] + forced[0], free[1] + forced[1]], -1)


def face_slacks(below, above):
    """(..., d) slacks below lo and above hi -> (..., 2d) in face order 2k, 2k+1 (verify.Plan)."""
    return jnp.stack([below, above], -1).reshape(*below.shape[:-1], 2 * below.shape[-1])


def box_slacks(cfg: RelaxConfig, inst: Instance, p: jax.Array):
    """Face slacks (>= 0 outside) of every box: p (C, T, d) for steps 1..T ->
    static (C, B, T, 2d) with mask (C, B, T), moving (C, I, K, 2d) with mask (C, I, K) for
    steps 1..K, K = `cfg.moving_steps` (after it no moving box counts)."""
    steps = jnp.arange(1, cfg.horizon + 1)
    lo, hi = inst.box_lo[None, :, None], inst.box_hi[None, :, None]
    pb = p[:, None]
    static = face_slacks(lo - pb, pb - hi)
    static_mask = inst.active[:, None, None] & inst.box_active[None, :, None] & (steps >= inst.box_from[:, None])[None]
    K = cfg.horizon if cfg.moving_steps is None else cfg.moving_steps
    mlo, mhi, pm = inst.moving_lo[None, :, 1 : K + 1], inst.moving_hi[None, :, 1 : K + 1], pb[:, :, :K]
    moving = face_slacks(mlo - pm, pm - mhi)
    moving_mask = inst.active[:, None, None] & (inst.moving_active[:, None] & (steps[:K] <= inst.moving_until[:, None]))[None]
    return static, static_mask, moving, moving_mask


def vehicle_pairs(n: int):
    i, j = np.triu_indices(n, 1)
    return jnp.asarray(i), jnp.asarray(j)


def arrival_steps(cfg: RelaxConfig, inst: Instance, states: jax.Array) -> jax.Array:
    """(C,) the first step from which each vehicle stays in its goal window; -1 never."""
    d = cfg.dim
    inside = jnp.all(jnp.abs(states[..., :d] - inst.goal[:, None]) <= cfg.vehicle.goal_tolerance, -1)  # (C, T+1)
    trailing = jnp.sum(jnp.cumprod(inside[:, ::-1], axis=1), axis=1)
    return jnp.where(trailing > 0, cfg.horizon + 1 - trailing, -1)


def violations(cfg: RelaxConfig, inst: Instance, states: jax.Array, controls: jax.Array):
    """The largest excess of a plan over the MILP's constraints (verify.constraints), with
    hard maxima and no margin (m or m/s; 0 for a plan the exact check accepts, up to
    rounding): (C,) over each vehicle's own constraints, and () over the coupling ones
    (separation, formation)."""
    lim, d = cfg.vehicle, cfg.dim
    p, v = states[:, 1:, :d], states[:, 1:, d:]
    normals = hgon_normals(lim.n_faces)
    own = [jnp.max(jnp.max(v[..., :2] @ normals.T, -1) - lim.v_max, -1),
           jnp.max(jnp.max(controls[..., :2] @ normals.T, -1) - lim.f_max, -1)]
    if d == 3:
        own.append(jnp.max(jnp.maximum(v[..., 2] - lim.vz_max, lim.vz_min - v[..., 2]), -1))
        own.append(jnp.max(jnp.maximum(controls[..., 2] - lim.fz_max, lim.fz_min - controls[..., 2]), -1))
    arrival = arrival_steps(cfg, inst, states)
    if lim.v_min > 0:
        before = jnp.arange(1, cfg.horizon + 1)[None] < jnp.where(arrival < 0, cfg.horizon + 1, arrival)[:, None]
        own.append(jnp.max(jnp.where(before, lim.v_min - jnp.max(v[..., :2] @ normals.T, -1), 0.0), -1))
    own.append(jnp.max(jnp.maximum(inst.position_min - p, p - inst.position_max), (-2, -1)))
    own.append(box_excess(cfg, inst, p))
    own.append(waypoint_excess(cfg, inst, p))
    # never arrives: by how far it misses the window at T (as the exact check reports it)
    own.append(jnp.where(arrival < 0, jnp.max(jnp.abs(states[:, -1, :d] - inst.goal), -1) - lim.goal_tolerance, 0.0))
    own = jnp.where(inst.active, jnp.max(jnp.maximum(jnp.stack(own), 0.0), 0), 0.0)
    coupled = [jnp.zeros(())]
    i, j = vehicle_pairs(inst.start.shape[0])
    if i.size:
        gap = jnp.max(jnp.abs(p[i] - p[j]), -1) - inst.separation
        coupled.append(jnp.max(jnp.where((inst.active[i] & inst.active[j])[:, None], -gap, 0.0)))
    if cfg.formation:
        off = jnp.max(jnp.abs(p - p[:1] - inst.formation[:, None]), -1) - inst.formation_tolerance  # (C, T)
        coupled.append(jnp.max(jnp.where(inst.active[:, None] & inst.formation_on[None, 1:], off, 0.0)))
    return own, jnp.maximum(jnp.max(jnp.stack(coupled)), 0.0)


def waypoint_distances(inst: Instance, p: jax.Array) -> jax.Array:
    """(C, W, K) m the per-axis (Chebyshev) distance of positions p (C, K, d) to each of
    the vehicle's waypoints."""
    return jnp.max(jnp.abs(p[:, None] - inst.waypoint[:, :, None]), -1)


def waypoint_excess(cfg: RelaxConfig, inst: Instance, p: jax.Array) -> jax.Array:
    """(C,) m by how far each vehicle misses its worst-missed waypoint (thesis 3.35) at
    positions p (C, T, d) of steps 1..T: per waypoint the nearest approach, per axis, less
    the goal tolerance; 0 when every waypoint is visited."""
    miss = waypoint_distances(inst, p) - cfg.vehicle.goal_tolerance  # (C, W, T)
    return jnp.max(jnp.where(inst.waypoint_active, jnp.min(miss, -1, initial=jnp.inf), 0.0), -1, initial=0.0)


def box_depths(cfg: RelaxConfig, inst: Instance, p: jax.Array, near_term: float = 0.0
               ) -> tuple[jax.Array, jax.Array]:
    """(C,) m each, how deep each vehicle goes into any static box or revealed pop-up, and
    into any moving box that counts, at positions p (C, T, d) of steps 1..T; 0 outside.
    near_term > 0 (steps): the depth at step k counts exp(-(k-1)/near_term) of itself."""
    static, sm, moving, mm = box_slacks(cfg, inst, p)

    def deepest(slack, mask):
        depth = jnp.max(jnp.where(mask, -jnp.max(slack, -1), 0.0), -2, initial=0.0)  # (C, steps)
        if near_term > 0:
            depth = depth * jnp.exp(-jnp.arange(depth.shape[-1]) / near_term)
        return jnp.max(depth, -1, initial=0.0)

    return deepest(static, sm), deepest(moving, mm)


def box_excess(cfg: RelaxConfig, inst: Instance, p: jax.Array) -> jax.Array:
    """(C,) m how deep each vehicle goes into any box that counts (static, pop-up, moving),
    at positions p (C, T, d) of steps 1..T; 0 outside all of them."""
    return jnp.maximum(*box_depths(cfg, inst, p))


def violation(cfg: RelaxConfig, inst: Instance, states: jax.Array, controls: jax.Array) -> jax.Array:
    """() the largest excess over any constraint (see `violations`)."""
    own, coupled = violations(cfg, inst, states, controls)
    return jnp.maximum(jnp.max(own), coupled)


def plan_of(cfg: RelaxConfig, inst: Instance, f: jax.Array) -> Relaxed:
    """The plan that flies forces f (C, T, d) N, with its MILP cost and exact violation."""
    d = cfg.dim
    states = states_of(cfg, inst, f)
    arrival = arrival_steps(cfg, inst, states)
    fuel = jnp.sum(inst.active[:, None, None] * jnp.abs(f))
    late = jnp.where(arrival < 0, cfg.horizon + 1, arrival)  # never arriving costs more than arriving at T
    cost = jnp.sum(jnp.where(inst.active, late, 0)) + inst.fuel_weight * fuel
    # the face with the most room, per box and step (plan order: static, pop-ups, moving)
    p = states[..., :d][:, None]  # (C, 1, T+1, d)
    static = face_slacks(inst.box_lo[None, :, None] - p, p - inst.box_hi[None, :, None])
    moving = face_slacks(inst.moving_lo[None] - p, p - inst.moving_hi[None])
    faces = jnp.argmax(jnp.concatenate([static, moving], 1), -1)
    return Relaxed(states, f, arrival, cost, violation(cfg, inst, states, f), faces)
