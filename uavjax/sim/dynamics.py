"""Linear vehicle dynamics (thesis 3.11-3.24) and differentiable constraint residuals.

State `s = [p, v]` (2-D: x, y, vx, vy; 3-D adds z, vz), control `u = f` in N.
Continuous `p' = v`, `v' = (f - D v) / m`, discretised EXACTLY with a zero-order hold
(matrix exponential of the augmented matrix), not with Euler steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp


@dataclass(frozen=True)
class VehicleLimits:
    """Static limits of a UAV type (the thesis's quadcopter, §3.4).

    mass kg; damping N s/m; speeds m/s; forces N; n_faces: H of the speed and force H-gons;
    goal_tolerance m: how close counts as arrived (δ of thesis 3.38).
    """

    mass: float = 2.0
    damping: float = 0.0
    v_min: float = 5.0
    v_max: float = 35.0
    vz_min: float = -5.0
    vz_max: float = 5.0
    f_max: float = 20.0
    fz_min: float = -20.0
    fz_max: float = 20.0
    n_faces: int = 16
    goal_tolerance: float = 5.0


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Trajectory:
    """Flown (or planned) motion of every UAV of a scenario.

    states: (..., C, T+1, 2d) [p m, v m/s]; controls: (..., C, T, d) N.
    """

    states: jax.Array
    controls: jax.Array


def discretize(dim: int, dt: float, mass: float, damping: float = 0.0):
    """Exact ZOH discretisation (thesis 3.23): returns Ad (2d, 2d) and Bd (2d, d).

    expm([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]] with A = [[0, I], [0, -D/m I]],
    B = [[0], [I/m]]; with D = 0 this is Ad = [[I, dt I], [0, I]], Bd = [[dt²/2m I], [dt/m I]].
    """
    eye = jnp.eye(dim)
    zero = jnp.zeros((dim, dim))
    a = jnp.block([[zero, eye], [zero, -damping / mass * eye]])
    b = jnp.concatenate([zero, eye / mass])
    n = 2 * dim
    aug = jnp.zeros((n + dim, n + dim)).at[:n, :n].set(a).at[:n, n:].set(b)
    e = jax.scipy.linalg.expm(aug * dt)
    return e[:n, :n], e[:n, n:]


def rollout(ad: jax.Array, bd: jax.Array, s0: jax.Array, controls: jax.Array) -> jax.Array:
    """States of one vehicle (thesis 3.24): s0 (2d,), controls (T, d) N -> (T+1, 2d)."""

    def step(s, u):
        s_next = ad @ s + bd @ u
        return s_next, s_next

    _, states = jax.lax.scan(step, s0, controls)
    return jnp.concatenate([s0[None], states])


def hgon_normals(n_faces: int) -> jax.Array:
    """Face normals of the H-gon of thesis 3.30: (H, 2) rows [sin(2πh/H), cos(2πh/H)]."""
    angle = 2 * jnp.pi * jnp.arange(1, n_faces + 1) / n_faces
    return jnp.stack([jnp.sin(angle), jnp.cos(angle)], axis=-1)


def speed_residual(v: jax.Array, limits: VehicleLimits) -> jax.Array:
    """Positive parts of the speed limits (3.28-3.31); v (..., d) m/s -> (...,) m/s.

    Horizontal: max over H-gon faces of `a_h·v - v_max`; the non-convex lower bound
    `v_min <= |v_xy|` holds when at least ONE face has `a_h·v >= v_min` (docs/models.md, "Dynamics":
    the thesis's own form bounds every face, which is wrong). Vertical (3-D): box bounds.
    """
    proj = v[..., :2] @ hgon_normals(limits.n_faces).T
    upper = jnp.max(proj, axis=-1) - limits.v_max
    lower = limits.v_min - jnp.max(proj, axis=-1)
    res = jnp.maximum(upper, 0.0) + jnp.maximum(lower, 0.0)
    if v.shape[-1] == 3:
        res = res + jnp.maximum(v[..., 2] - limits.vz_max, 0.0) + jnp.maximum(limits.vz_min - v[..., 2], 0.0)
    return res


def force_residual(f: jax.Array, limits: VehicleLimits) -> jax.Array:
    """Positive part of the force H-gon (3.33) and the vertical force bounds; (..., d) N -> (...,) N."""
    proj = f[..., :2] @ hgon_normals(limits.n_faces).T
    res = jnp.maximum(jnp.max(proj, axis=-1) - limits.f_max, 0.0)
    if f.shape[-1] == 3:
        res = res + jnp.maximum(f[..., 2] - limits.fz_max, 0.0) + jnp.maximum(limits.fz_min - f[..., 2], 0.0)
    return res


def box_bound_residual(p: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """Distance outside the position box (3.25-3.27): p (..., d) m -> (...,) m, 0 inside."""
    return jnp.sum(jnp.maximum(lo - p, 0.0) + jnp.maximum(p - hi, 0.0), axis=-1)


def box_penetration(p: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """How deep p lies inside a no-fly box (3.34): (..., d) -> (...,) m, 0 outside.

    The avoidance disjunction holds when at least one face slack `lo_k - p_k` or
    `p_k - hi_k` is >= 0; the residual is the smallest violation, i.e. the distance to
    the nearest face from inside. lo, hi broadcast against p, so moving boxes per step work.
    """
    slack = jnp.concatenate([lo - p, p - hi], axis=-1)
    return jnp.maximum(-jnp.max(slack, axis=-1), 0.0)


def signed_box_distance(p: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """Signed Euclidean distance from p to a box: > 0 outside, < 0 inside; (..., d) -> (...,) m."""
    outside = jnp.maximum(jnp.maximum(lo - p, p - hi), 0.0)
    inside = jnp.minimum(jnp.max(jnp.maximum(lo - p, p - hi), axis=-1), 0.0)
    return safe_norm(outside) + inside


def safe_norm(x: jax.Array, axis: int = -1) -> jax.Array:
    """Euclidean norm whose gradient at 0 is 0, not NaN."""
    sq = jnp.sum(x**2, axis=axis)
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)
